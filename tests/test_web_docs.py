"""docs/web.md matches the code: every web option and endpoint is in it; the page is package data."""

import re
from pathlib import Path

from deploy import drive, web
from deploy.web_server import ROUTES

REPO = Path(__file__).resolve().parents[1]
DOC = (REPO / "docs" / "web.md").read_text()


def test_every_web_option_is_documented() -> None:
    drive_flags = {f for a in drive.build_parser()._actions for f in a.option_strings}
    web_flags = {f for a in web.build_parser()._actions for f in a.option_strings} - drive_flags
    assert {"--host", "--port", "--token", "--deadman", "--record-out"} <= web_flags
    for flag in web_flags:
        assert f"`{flag}`" in DOC, f"{flag} is not in docs/web.md"


def test_every_endpoint_is_documented() -> None:
    table = set(re.findall(r"^\| `(?:GET|POST) (/[a-z.]*)", DOC, flags=re.M))
    assert table == {path for path, _ in ROUTES}


def test_page_is_package_data_and_self_contained() -> None:
    pyproject = (REPO / "pyproject.toml").read_text()
    assert 'deploy = ["web_static/*.html"]' in pyproject and '"tornado>=6.4"' in pyproject
    page = (REPO / "deploy" / "web_static" / "index.html").read_text()
    assert not re.search(r"""(src|href)=["'](https?:)?//""", page)  # nothing from another host
    assert "fetch(\"/status\"" in page and "/heartbeat" in page

"""docs/robot.md matches the code: the exit-code table is ExitCode, every option is documented."""

import re
from pathlib import Path

from deploy import drive, record
from deploy.spec import ExitCode

DOC = (Path(__file__).resolve().parents[1] / "docs" / "robot.md").read_text()


def exit_code_table() -> dict[int, str]:
    section = DOC[DOC.index("### Exit codes"):]
    section = section[: section.index("\n\n", section.index("| code |"))]
    rows = re.findall(r"^\| (\d+) \| ([A-Z_]+) \| (.+) \|$", section, flags=re.M)
    assert all(cause.strip() for _, _, cause in rows)
    return {int(code): name for code, name, _ in rows}


def test_exit_code_table_is_the_enum() -> None:
    assert exit_code_table() == {int(c): c.name for c in ExitCode}


def test_every_option_is_documented() -> None:
    for parser in (drive.build_parser(), record.build_parser()):
        for action in parser._actions:
            for flag in action.option_strings:
                if flag.startswith("--") and flag != "--help":
                    assert f"`{flag}" in DOC or f"/{flag}" in DOC, f"{parser.prog} {flag} is not in docs/robot.md"

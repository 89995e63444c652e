"""Closed-loop score: device latency, track groups, fractions, and failures recorded instead of raised."""

from __future__ import annotations

import json
import re
from dataclasses import replace

import pytest

from deploy.decision import DecisionConfig
from sim_policies import Constant, Raises, save
from spn_torch.lane.closed_loop import (ClosedLoopConfig, DeviceConfig, closed_loop_metrics, evaluate, load_device,
                                        score_line)
from spn_torch.lane.run_settings import SettingsError, settings_from_mapping
from spn_torch.lane.sim_tracks import load_track, sharpest_turn_s
from spn_torch.lane.world.track import Track

SMALL = {"tracks": ["square"], "heldout_kinds": ["polygon"], "heldout_seeds": [0], "distance_m": 1.5, "start": "zero",
         "lead_m": 0.5}


def test_device_files_and_latency():
    pi3, fixed = load_device("pi3"), load_device("fixed150")
    assert pi3.latency(7.5) == pytest.approx(0.03) and pi3.latency_factor == 4.0
    assert fixed.latency(7.5) == fixed.latency(None) == 0.15
    assert load_device("2.5").latency(10.0) == pytest.approx(0.025)
    assert load_device({"name": "mine", "latency_factor": None, "latency_s": 0.3}).latency(1.0) == 0.3
    with pytest.raises(ValueError, match="set exactly one"):
        DeviceConfig(latency_factor=4.0, latency_s=0.1)
    with pytest.raises(ValueError, match=r"device\.latency_s must be a number >= 0"):
        load_device({"latency_factor": None, "latency_s": -1})
    with pytest.raises(ValueError, match=r"device 'phone': expected one of \['fixed150', 'pi3'\]"):
        load_device("phone")
    with pytest.raises(ValueError, match="measured ms/frame"):
        pi3.latency(None)


def test_config_fields_are_checked_by_name():
    cfg = settings_from_mapping(ClosedLoopConfig, {**SMALL, "decision": {"confidence_floor": 0.6}}, "closed_loop")
    assert cfg.tracks == ("square",) and cfg.decision == DecisionConfig(confidence_floor=0.6)
    assert cfg.track_specs() == [("square", "paper"), ("polygon:0", "heldout")]
    for bad, message in [({"distanse_m": 2}, r"unknown field\(s\) \['distanse_m'\]"),
                         ({"distance_m": -1}, r"closed_loop\.distance_m must be a positive number"),
                         ({"heldout_kinds": ["spiral"]}, r"closed_loop\.heldout_kinds: unknown kind"),
                         ({"start": "middle"}, r"closed_loop\.start must be 'zero' or 'sharpest'"),
                         ({"decision": {"confidence_floor": 2}}, r"closed_loop\.decision: DecisionConfig\.confidence")]:
        with pytest.raises(SettingsError, match=message):
            settings_from_mapping(ClosedLoopConfig, bad, "closed_loop")


def test_expert_scores_one_and_the_record_has_every_group():
    cfg = settings_from_mapping(ClosedLoopConfig, SMALL, "closed_loop")
    r = evaluate("expert", cfg, load_device("fixed150"))
    assert r["status"] == "ok" and r["error"] is None and r["score"] == 1.0 and r["latency_s"] == 0.15
    assert r["tracks"]["square"] == {"group": "paper", "runs": 1, "failed": 0, "finished": 1.0, "in_lane": 1.0,
                                     "errors": []}
    assert r["paper"]["runs"] == r["heldout"]["runs"] == 1 and r["overall"]["finished"] == 1.0
    polygon = next(x for x in r["runs"] if x["track"] == "polygon:0")
    track = load_track("polygon:0")  # held-out runs start lead_m before the sharpest turn, paper runs at 0
    assert polygon["start_s"] == pytest.approx((sharpest_turn_s(track) - 0.5) % track.length)
    assert next(x for x in r["runs"] if x["track"] == "square")["start_s"] == 0.0
    assert polygon["progress_m"] >= 1.5
    json.dumps(r)  # metrics.json-ready
    assert "closed loop score 1.000" in score_line(r)


def test_a_policy_that_misses_the_corner_scores_low(tmp_path):
    up = save(Constant([1.0, 0.0, 0.0]), tmp_path / "up.pt")  # the square's first corner is 1.1 m ahead
    block = {"tracks": ["square"], "heldout_kinds": [], "distance_m": 2.0, "start": "zero"}
    r = closed_loop_metrics(up, {"closed_loop": block, "device": {"name": "pi3"}}, 2.0)
    assert r["status"] == "ok" and r["tracks"]["square"]["finished"] == 0.0 and r["score"] < 0.6
    assert r["latency_s"] == pytest.approx(0.008) and r["heldout"]["runs"] == 0


def test_every_default_run_contains_a_corner(tmp_path):
    """The default runs are short (train.py's cost), so each starts just before its track's
    sharpest turn: a policy that never steers finishes none of them."""
    up = save(Constant([1.0, 0.0, 0.0]), tmp_path / "up.pt")
    r = closed_loop_metrics(up, {"device": {"name": "pi3"}}, 2.0)
    assert r["status"] == "ok" and len(r["runs"]) == 5, r.get("error")
    assert [x["finished"] for x in r["runs"]] == [False] * 5 and r["overall"]["finished"] == 0.0
    assert all(x["start_s"] > 0 for x in r["runs"])


def test_sharpest_starts_are_off_centre_towards_the_inside_of_the_turn():
    """A centred start hid the old default policy's square failure; runs start
    ``start_offset_frac`` of the half lane towards the inside of the sharpest turn."""
    cfg = ClosedLoopConfig()
    square = load_track("square")  # counterclockwise: left turns, inside = left = positive offset
    sim = cfg.sim_config(load_device("pi3"), square, "paper")
    assert sim.start_offset == pytest.approx(0.35 * square.lane_width / 2) and sim.start_offset > 0
    mirrored = Track(square.centerline[::-1].copy(), square.lane_width, square.band_width, name="cw")
    assert cfg.sim_config(load_device("pi3"), mirrored, "paper").start_offset == pytest.approx(-sim.start_offset)
    centred = replace(cfg, start_offset_frac=0.0).sim_config(load_device("pi3"), square, "paper")
    assert centred.start_offset == 0.0
    assert replace(cfg, start="zero").sim_config(load_device("pi3"), square, "paper").start_offset == 0.0
    with pytest.raises(SettingsError, match=r"closed_loop\.start_offset_frac must be a number in \[0, 0\.9\]"):
        settings_from_mapping(ClosedLoopConfig, {"start_offset_frac": 1.5}, "closed_loop")


@pytest.mark.parametrize("make, block, message", [
    (lambda p: str(p / "missing.pt"), SMALL, "missing.pt: cannot load policy"),
    (lambda p: save(Raises(after=4), p / "r.pt"), SMALL, "sensor exploded"),
    (lambda p: save(Constant([1.0, 0.0, 0.0]), p / "up.pt"), {**SMALL, "timeout_s": 0.05}, "timeout_s|wall-clock"),
    (lambda p: save(Constant([1.0, 0.0, 0.0]), p / "up.pt"), {**SMALL, "laps": 0}, r"closed_loop\.laps must be"),
    (lambda p: save(Constant([1.0, 0.0, 0.0]), p / "up.pt"), {**SMALL, "tracks": ["nowhere"]}, "unknown track"),
])
def test_failures_are_recorded_never_raised(tmp_path, make, block, message):
    r = closed_loop_metrics(make(tmp_path), {"closed_loop": block, "device": {"name": "pi3"}}, 5.0)
    assert r["status"] == "failed"
    assert re.search(message, r["error"]), r["error"]


def test_disabled_and_missing_blocks():
    assert closed_loop_metrics("nowhere.pt", {"closed_loop": {"enabled": False}}, 1.0)["status"] == "disabled"
    r = closed_loop_metrics("nowhere.pt", {}, None)  # defaults: pi3 needs the measured ms/frame
    assert r["status"] == "failed" and "ms/frame" in r["error"]


def test_choose_by_closed_loop_score_prefers_the_driver_over_accuracy(tmp_path):
    from spn_torch.lane.studies import Model, closed_loop_choice

    up = save(Constant([1.0, 0.0, 0.0]), tmp_path / "up.pt")
    models = {"up": Model("up", up, 0.95, 1.0), "expert": Model("expert", "expert", 0.7, 5.0),
              "slow": Model("slow", "expert", 0.99, 500.0)}
    config = settings_from_mapping(ClosedLoopConfig, {"tracks": ["square"], "heldout_kinds": ["polygon"]}, "closed_loop")
    res = closed_loop_choice(models, 4.0, budget=0.1, config=config)
    assert res["choice"] == "expert" and "closed-loop score 1.000" in res["why"], res["why"]
    cands = {c["model"]: c for c in res["candidates"]}
    assert cands["up"]["closed_loop_score"] < 1.0 and cands["up"]["finished"] == 0.0
    assert cands["expert"]["latency_s"] == pytest.approx(0.02) and "budget" in cands["slow"]["excluded"]

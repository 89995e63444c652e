"""Closed-loop simulator: expert laps, UP-only crash, latency degradation, determinism, bad policies."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from sim_policies import Brightness, Constant, Raises, WrongShape, save
from spn_torch.lane.sim import (ExpertPolicy, Latency, PolicyError, RobotConfig, RuntimePolicy, SimConfig, SlowPolicy,
                                run_safe, simulate)
from spn_torch.lane.sim_report import overlay_frame, write_run_report
from spn_torch.lane.sim_tracks import load_track, track_from_pieces
from spn_torch.lane.studies import Model, choose_model, latency_sweep, pick_table4_models


@pytest.mark.parametrize("name", ["square", "figure_eight", "mountain"])
def test_expert_finishes_paper_tracks_at_zero_latency(name):
    track = load_track(name)
    m = simulate(track, ExpertPolicy(track), 0.0).metrics
    assert m["status"] == "ok" and m["finished"], m
    assert m["in_lane_pct"] == 100.0 and m["off_lane_events"] == 0 and m["laps_completed"] == 1
    assert m["decisions_per_second"] == pytest.approx(1 / 0.03, rel=0.05)  # frame-limited at 0 latency


def test_always_up_leaves_the_lane_on_the_first_corner(tmp_path):
    track = load_track("square")  # starts mid-side: the first corner is 1.2 m ahead
    r = run_safe(track, save(Constant([1.0, 0.0, 0.0]), tmp_path / "up.pt"), 0.0)
    m = r.metrics
    assert m["status"] == "ok", m
    assert not m["finished"] and m["off_lane_events"] >= 1 and m["lost"]
    assert 1.0 < m["first_off_lane_at_m"] < 2.4 and m["action_counts"][1:] == [0, 0]
    assert m["in_lane_pct"] < 25


def test_slowed_policy_degrades_in_lane_on_track1():
    track = load_track("figure_eight")
    fast = simulate(track, ExpertPolicy(track), "measured").metrics
    slow_policy = SlowPolicy(ExpertPolicy(track), delay=0.02)
    slow = simulate(track, slow_policy, Latency("measured", factor=40.0), SimConfig(calibration_calls=5)).metrics
    assert fast["in_lane_pct"] == 100.0 and fast["latency_mean_s"] < 0.05
    assert slow["latency_mean_s"] > 0.7
    assert slow["in_lane_pct"] < fast["in_lane_pct"] - 5
    assert slow["decisions_per_second"] < 2


def test_fixed_latency_holds_the_previous_action():
    track = load_track("square")
    r = simulate(track, ExpertPolicy(track), 0.25, SimConfig(max_time=5.0))
    d = r.decisions
    assert np.allclose(d["effect_t"] - d["t"], 0.25)
    assert np.allclose(np.diff(d["t"]), 0.25)  # the next decision starts when this one takes effect


def test_results_are_deterministic_for_a_seed(tmp_path):
    track = load_track("mountain")
    path = save(Brightness(), tmp_path / "b.pt")
    cfg = SimConfig(max_time=4.0, seed=3, appearance="sample")
    a, b = (run_safe(track, path, 0.1, config=cfg) for _ in range(2))
    c = run_safe(track, path, 0.1, config=SimConfig(max_time=4.0, seed=4, appearance="sample"))
    assert a.ok and b.ok
    assert np.array_equal(a.trace, b.trace) and np.array_equal(a.decisions["probs"], b.decisions["probs"])
    assert {k: v for k, v in a.metrics.items() if k != "compute_ms_median"} == {
        k: v for k, v in b.metrics.items() if k != "compute_ms_median"}
    assert not np.array_equal(a.decisions["probs"], c.decisions["probs"])


def test_distribution_latency_is_seeded(tmp_path):
    dist = tmp_path / "lat.json"
    dist.write_text(json.dumps({"ms": [50, 100, 300]}))
    track = load_track("square")
    lat = Latency.parse(f"dist:{dist}")
    a = simulate(track, ExpertPolicy(track), lat, SimConfig(max_time=5.0, seed=1)).decisions
    b = simulate(track, ExpertPolicy(track), lat, SimConfig(max_time=5.0, seed=1)).decisions
    assert np.array_equal(a["effect_t"], b["effect_t"])
    assert set(np.round(a["effect_t"] - a["t"], 6)) <= {0.05, 0.1, 0.3}


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda p: str(p / "missing.pt"), "cannot load policy"),
        (lambda p: save(WrongShape(), p / "w.pt"), "returned 2 values"),
        (lambda p: save(Constant([float("nan"), 0.0, 0.0]), p / "n.pt"), "non-finite"),
        (lambda p: save(Constant([5.0, -3.0, -1.0]), p / "logits.pt"), "not probabilities"),
        (lambda p: save(Constant([0.5, 0.2, 0.2]), p / "sum.pt"), "is not 1"),
        (lambda p: save(Raises(after=5), p / "r.pt"), "sensor exploded"),
    ],
)
def test_bad_policies_end_the_run_with_a_recorded_failure(tmp_path, make, message):
    r = run_safe(load_track("square"), make(tmp_path), 0.0, config=SimConfig(max_time=3.0))
    assert r.metrics["status"] == "failed" and message in r.metrics["error"]
    assert r.metrics["finished"] is False


def test_sweep_goes_on_after_a_failing_policy(tmp_path):
    res = latency_sweep({"broken": str(tmp_path / "nope.pt"), "expert": "expert"}, [0.0, 0.5], tmp_path, track="square",
                        config=SimConfig(max_time=8.0))
    assert all(r["failed"] == 1 for r in res["results"]["broken"])
    assert all(r["failed"] == 0 for r in res["results"]["expert"])
    assert (tmp_path / "latency_sweep.png").exists() and (tmp_path / "latency_sweep.json").exists()


def test_model_picks_and_choice_for_a_device():
    models = [Model("slow", "a", 0.9, 170.0), Model("mid", "b", 0.85, 50.0), Model("fast", "c", 0.7, 10.0),
              Model("dominated", "d", 0.6, 60.0)]
    picks = pick_table4_models(models)
    assert [picks[r][0].name for r in ("accurate", "balanced", "fast")] == ["slow", "mid", "fast"]
    curve = [{"latency_s": x, "in_lane_pct": 100 - 100 * x, "runs": 1, "failed": 0} for x in (0.0, 0.4, 0.8)]
    sweep = {"results": {m.name: curve for m in models[:3]}}
    chosen = {m.name: m for m in models[:3]}
    res = choose_model(sweep, chosen, factor=4.0)
    assert res["choice"] == "fast" and "fast" in res["why"]
    res = choose_model(sweep, {"slow": chosen["slow"]}, factor=4.0, budget=0.3)
    assert res["choice"] is None and "budget" in res["why"]


def test_robot_wheel_ratios_are_configurable():
    r = RobotConfig()
    assert r.wheel_speeds(1) == pytest.approx((0.2 * 2 / 3, 0.2)) and r.wheel_speeds(2) == pytest.approx((0.2, 0.2 * 2 / 3))
    spin = RobotConfig(inner_ratio=-1.0).twists()
    assert spin[1, 0] == pytest.approx(0.0) and spin[1, 1] > 0 > spin[2, 1]


def test_tracks_as_data(tmp_path):
    spec = {"name": "oval", "lane_width": 0.4, "pieces": [{"straight": 1.0}, {"arc": 0.5, "angle": 180},
                                                          {"straight": 1.0}, {"arc": 0.5, "angle": 180}]}
    oval = track_from_pieces(spec)
    assert oval.length == pytest.approx(2 + np.pi, rel=1e-3)
    path = tmp_path / "oval.json"
    path.write_text(json.dumps(spec))
    track = load_track(str(path))
    assert simulate(track, ExpertPolicy(track), 0.0).metrics["finished"]
    oval.to_json(tmp_path / "poly.json")
    assert load_track(str(tmp_path / "poly.json")).length == pytest.approx(oval.length, rel=1e-6)
    with pytest.raises(ValueError, match="pieces\\[0\\]"):
        track_from_pieces({"pieces": [{"bend": 1}]})
    with pytest.raises(ValueError, match="unknown track"):
        load_track("nowhere")


def test_latency_parse():
    assert Latency.parse("0.15") == Latency("fixed", 0.15)
    assert Latency.parse("measured*pi3") == Latency("measured", factor=4.0)
    assert Latency.parse("live*2.5").factor == 2.5
    with pytest.raises(ValueError, match="factor"):
        Latency.parse("measured*phone")


def test_report_video_and_trace(tmp_path):
    track = load_track("square")
    r = simulate(track, ExpertPolicy(track), 0.1, SimConfig(max_time=1.5, record_frames=True, record_every=3))
    paths = write_run_report(r, track, tmp_path, video="run.gif")
    assert {p.name for p in paths} == {"report.json", "report.md", "run.gif", "trace.png"}
    assert json.loads((tmp_path / "report.json").read_text())["metrics"]["policy"] == "expert"
    img = overlay_frame(r.frames[0], [0.2, 0.5, 0.3], 1)
    assert img.shape == (45 * 4 + 60, 320, 3) and img.dtype == np.uint8


def test_policy_file_load_error_is_policy_error(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_text("not a zip")
    with pytest.raises(PolicyError, match="bad.pt"):
        RuntimePolicy.load(bad)
    no_meta = tmp_path / "nometa.pt"
    torch.jit.save(torch.jit.script(Brightness()), str(no_meta), _extra_files={"metadata.json": "{}"})
    with pytest.raises(PolicyError, match="nometa.pt.*schema"):
        RuntimePolicy.load(no_meta)


def test_decision_function_and_speed_are_pluggable():
    from spn_torch.lane.sim import Command, Simulation

    track = load_track("square")
    calls = []

    def always_left_half_speed(probs, log_px, state, config):
        calls.append((probs.copy(), log_px, state, config))
        return Command(1, 0.5, "test", 1.0, False), state + 1

    sim = Simulation(track, ExpertPolicy(track), 0.1, SimConfig(max_time=2.0), decide=always_left_half_speed,
                     decide_config={"floor": 0.4}, decide_state=0)
    r = sim.run()
    full = simulate(track, ExpertPolicy(track), 0.1, SimConfig(max_time=2.0)).metrics
    assert r.metrics["action_counts"] == [0, len(calls), 0] and calls[-1][2] == len(calls) - 1
    assert calls[0][3] == {"floor": 0.4} and calls[0][1] is None and calls[0][0].shape == (3,)
    left_speed = RobotConfig().twists()[1, 0]
    # the first 0.1 s drive UP at full speed, then LEFT at half speed
    assert r.metrics["distance_m"] == pytest.approx(0.1 * 0.2 + 1.9 * 0.5 * left_speed, rel=1e-6)
    assert full["distance_m"] > r.metrics["distance_m"]


def test_stepping_a_simulation_by_hand_matches_run():
    from spn_torch.lane.sim import Simulation

    track = load_track("mountain")
    cfg = SimConfig(max_time=3.0)
    sim = Simulation(track, ExpertPolicy(track), 0.05, cfg)
    sim.start()
    steps = 0
    while sim.step():
        steps += 1
    manual = sim.result()
    sim.close()
    auto = simulate(track, ExpertPolicy(track), 0.05, cfg)
    assert steps + 1 == len(manual.trace) - 1 and np.array_equal(manual.trace, auto.trace)


def test_lane_narrower_than_the_robot_is_refused():
    from spn_torch.lane.world.track_checks import TrackError

    track = load_track("mountain")  # 0.26 m lane
    with pytest.raises(TrackError, match="narrower than the robot"):
        simulate(track, ExpertPolicy(track), 0.0, SimConfig(max_time=1.0), RobotConfig(width=0.3))


def test_expert_drives_a_held_out_track_with_sharp_corners():
    track = load_track("polygon:1")
    assert track.name == "polygon_1"
    m = simulate(track, ExpertPolicy(track), 0.0).metrics
    assert m["finished"] and m["in_lane_pct"] == 100.0, m

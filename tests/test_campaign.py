"""Campaigns (sitl.campaign): spec errors, sampling, crash detection, the three engines give
the same table, resume, replay, the summary's statistics."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hexlink.config import config_from_dict
from hexlink.errors import ConfigError
from sitl.campaign.channel import FeedbackChannel
from sitl.campaign.cli import replay, run_campaign
from sitl.campaign.evaluate import CrashMonitor, judge
from sitl.campaign.flight import fly, run_config_dict
from sitl.campaign.report import average_ranks, point_biserial, rank_biserial, summarize
from sitl.campaign.sampling import make_run, run_seed, sample_parameters
from sitl.campaign.spec import CrashConfig, Thresholds, load_spec, spec_from_dict
from sitl.campaign.table import TABLE, read_table

ROOT = Path(__file__).resolve().parents[1]
PATENT = str(ROOT / "config" / "patent-hex.toml")

MISSION = """
end_s = 4.0
[[event]]
t_s = 0.2
kind = "arm"
[[event]]
t_s = 0.3
kind = "goto"
position_ned_m = [0.0, 0.0, -1.0]
[[event]]
t_s = 2.5
kind = "goto"
position_ned_m = [0.3, 0.0, -1.0]
[[step]]
name = "take-off"
dof = "z"
t_start_s = 0.3
t_end_s = 2.5
[[step]]
name = "x +0.3 m"
dof = "x"
t_start_s = 2.5
t_end_s = 4.0
"""

DISTRIBUTIONS = """
[distributions]
mass_scale = { kind = "uniform", low = 0.9, high = 1.3 }
k1_scale = { kind = "normal", mean = 1.0, std = 0.05 }
rotor_efficiency = { kind = "uniform", low = 0.9, high = 1.0 }
fault_rotor = { kind = "choice", values = [0, 1, 4] }
fault_time_s = { kind = "uniform", low = 2.0, high = 3.0 }
fault_efficiency = { kind = "uniform", low = 0.3, high = 0.9 }
wind_speed_m_s = { kind = "uniform", low = 0.0, high = 4.0 }
wind_direction_deg = { kind = "uniform", low = -180.0, high = 180.0 }
gust_amplitude_m_s = { kind = "choice", values = [0.0, 1.0] }
position_noise_m = { kind = "uniform", low = 0.0, high = 0.01 }
feedback_delay_s = { kind = "choice", values = [0.0, 0.004] }
feedback_drop_rate = { kind = "uniform", low = 0.0, high = 0.1 }
initial_yaw_deg = { kind = "uniform", low = -20.0, high = 20.0 }
"""

THRESHOLDS = """
[thresholds]
max_tilt_deg = 12.0
min_altitude_margin_m = 0.5
max_overshoot_pct = 25.0
"""


def write_spec(tmp_path: Path, runs: int = 4, seed: int = 11, extra: str = DISTRIBUTIONS + THRESHOLDS) -> Path:
    (tmp_path / "mission.toml").write_text(MISSION, "utf-8")
    p = tmp_path / "spec.toml"
    p.write_text(f'base_config = "{PATENT}"\nmission = "mission.toml"\nruns = {runs}\nseed = {seed}\n' + extra, "utf-8")
    return p


# ---------------------------------------------------------------------------- the spec


@pytest.mark.parametrize(
    "body, field",
    [
        ("runs = 0", "runs"),
        ('runs = 3\n[distributions]\nmass = { kind = "uniform", low = 1, high = 2 }', "distributions.mass"),
        (
            'runs = 3\n[distributions]\nmass_scale = { kind = "uniform", low = 2, high = 1 }',
            "distributions.mass_scale.high",
        ),
        (
            'runs = 3\n[distributions]\nmass_scale = { kind = "uniform", low = 0.5, high = 20 }',
            "distributions.mass_scale",
        ),
        (
            'runs = 3\n[distributions]\nfault_rotor = { kind = "uniform", low = 0, high = 6 }',
            "distributions.fault_rotor",
        ),
        ('runs = 3\n[distributions]\nmass_scale = { kind = "lognormal", mu = 0 }', "distributions.mass_scale"),
        (
            'runs = 3\n[distributions]\nfeedback_drop_rate = { kind = "normal", mean = 0.95, std = 0.1 }',
            "distributions.feedback_drop_rate",
        ),
        ("runs = 3\n[thresholds]\nmax_tilt_deg = -1", "thresholds.max_tilt_deg"),
        ("runs = 3\n[thresholds]\nmax_tilts = 10", "thresholds.max_tilts"),
        ('runs = 3\nmission = "nope.toml"', "mission"),
        ("runs = 3\nphysics_rate_hz = 300", "physics_rate_hz"),  # 1.2 steps per 250 Hz feedback period
        ("runs = 3\nphysics_rate_hz = 0", "physics_rate_hz"),
    ],
    ids=lambda v: v if isinstance(v, str) and "\n" not in v else None,
)
def test_bad_spec_names_the_field(tmp_path, body, field):
    p = tmp_path / "s.toml"
    p.write_text(f'base_config = "{PATENT}"\n{body}\n', "utf-8")
    with pytest.raises(ConfigError) as e:
        load_spec(p)
    assert e.value.field == field, str(e.value)
    assert "\n" not in str(e.value)


def test_bad_mission_file_names_its_field(tmp_path):
    (tmp_path / "m.toml").write_text('end_s = 5\n[[event]]\nt_s = 1\nkind = "goto"\nposition_ned_m = [0, 0]\n', "utf-8")
    p = tmp_path / "s.toml"
    p.write_text(f'base_config = "{PATENT}"\nmission = "m.toml"\nruns = 1\n', "utf-8")
    with pytest.raises(ConfigError) as e:
        load_spec(p)
    assert e.value.field.startswith("event[0].goto.position_ned_m") or e.value.field.startswith(
        "event[0].position_ned_m"
    ), str(e.value)


def test_cli_bad_spec_exits_2_with_one_line(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(
        (
            f'base_config = "{PATENT}"\nruns = 2\n[distributions]\n'
            'wind_speed_m_s = { kind = "uniform", low = -1, high = 2 }\n'
        ),
        "utf-8",
    )
    r = subprocess.run(
        [sys.executable, "-m", "hexlink.cli", "campaign", str(p), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "distributions.wind_speed_m_s" in lines[0], r.stderr


def test_physics_rate_reaches_every_run_and_the_fingerprint(tmp_path):
    base = {"base_config": str(PATENT), "runs": 2}
    own, fast = spec_from_dict(base), spec_from_dict({**base, "physics_rate_hz": 250.0})
    # the airframe's own rate (the config default, 1 kHz) when not given
    assert config_from_dict(run_config_dict(make_run(own, 0)), "run").sim.physics_rate_hz == 1000.0
    assert own.fingerprint != fast.fingerprint  # a resumed campaign cannot mix the two
    cfg = config_from_dict(run_config_dict(make_run(fast, 0)), "run")
    assert cfg.sim.physics_rate_hz == 250.0


def test_hexlink_cli_does_not_import_sitl():
    code = (
        "import sys, hexlink.cli; hexlink.cli.build_parser(); "
        "print(any(m == 'sitl' or m.startswith('sitl.') for m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert out.stdout.strip() == "False", out.stderr


# ---------------------------------------------------------------------------- sampling


def test_run_seeds_are_stable_and_distinct():
    seeds = [run_seed(5, i) for i in range(2000)]
    assert seeds == [run_seed(5, i) for i in range(2000)]
    assert len(set(seeds)) == len(seeds)
    assert seeds[:5] != [run_seed(6, i) for i in range(5)]
    assert all(0 <= s < 2**32 for s in seeds)


def test_samples_follow_their_distributions(tmp_path):
    loaded = load_spec(write_spec(tmp_path))
    draws = [sample_parameters(loaded, run_seed(1, i)) for i in range(3000)]
    m = np.array([d["mass_scale"] for d in draws])
    assert m.min() >= 0.9 and m.max() <= 1.3
    # uniform on [0.9, 1.3]: mean 1.1, sd 0.4/sqrt(12); the sample mean within 4 standard errors
    assert abs(m.mean() - 1.1) < 4 * (0.4 / math.sqrt(12)) / math.sqrt(len(m))
    k1 = np.array([d["k1_scale"] for d in draws])
    assert abs(k1.mean() - 1.0) < 4 * 0.05 / math.sqrt(len(k1)) and abs(k1.std() - 0.05) < 0.005
    rotors = [d["fault_rotor"] for d in draws]
    assert set(rotors) == {0.0, 1.0, 4.0}
    for v in (0.0, 1.0, 4.0):  # equal weights: each ~1/3
        assert abs(rotors.count(v) / len(rotors) - 1 / 3) < 4 * math.sqrt(2 / 9 / len(rotors))
    eff = np.array([[d[f"efficiency_{i}"] for i in range(1, 7)] for d in draws])
    assert eff.min() >= 0.9 and eff.max() <= 1.0
    assert abs(np.corrcoef(eff[:, 0], eff[:, 1])[0, 1]) < 0.1  # drawn independently per rotor


def test_truncated_normal_stays_inside_and_parameters_are_independent(tmp_path):
    spec = f'base_config = "{PATENT}"\nruns = 1\n[distributions]\n'
    a = spec_from_dict(
        __import__("tomllib").loads(
            spec + 'wind_speed_m_s = { kind = "normal", mean = 0.5, std = 2.0, low = 0.0, high = 3.0 }\n'
        )
    )
    b = spec_from_dict(
        __import__("tomllib").loads(
            spec + 'wind_speed_m_s = { kind = "normal", mean = 0.5, std = 2.0, low = 0.0, high = 3.0 }\n'
            'mass_scale = { kind = "uniform", low = 1, high = 2 }\n'
        )
    )
    for i in range(500):
        s = run_seed(3, i)
        wa, wb = sample_parameters(a, s), sample_parameters(b, s)
        assert 0.0 <= wa["wind_speed_m_s"] <= 3.0
        assert wa["wind_speed_m_s"] == wb["wind_speed_m_s"]  # adding a distribution changes no other draw


def test_parameters_reach_the_plant(tmp_path):
    loaded = load_spec(write_spec(tmp_path))
    run = make_run(loaded, 0)
    p = run.params
    mm = run.scenario.mismatch
    assert mm.mass_scale == pytest.approx(p["mass_scale"]) and mm.thrust_coeff_scale == pytest.approx(p["k1_scale"])
    w = run.sim_overrides["wind_ned_m_s"]
    assert math.hypot(w[0], w[1]) == pytest.approx(p["wind_speed_m_s"])
    assert math.degrees(math.atan2(w[1], w[0])) == pytest.approx(p["wind_direction_deg"])
    assert run.scenario.initial_euler_deg[2] == p["initial_yaw_deg"]
    assert run.feedback_delay_periods == round(p["feedback_delay_s"] * 250)
    assert run.sim_overrides["seed"] == run.seed
    effs = {f.rotor: f.efficiency for f in run.scenario.faults if f.time_s == 0.0}
    assert effs == {i: p[f"efficiency_{i}"] for i in range(1, 7)} or p["fault_time_s"] == 0.0


def test_feedback_channel_delay_and_loss():
    ch = FeedbackChannel(delay_periods=2)
    assert [ch.push(k) for k in range(6)] == [None, None, 0, 1, 2, 3]
    lossy = FeedbackChannel(drop_rate=0.25, seed=9)
    got = [lossy.push(k) for k in range(4000)]
    assert abs(got.count(None) / 4000 - 0.25) < 4 * math.sqrt(0.25 * 0.75 / 4000)
    again = FeedbackChannel(drop_rate=0.25, seed=9)
    assert [again.push(k) for k in range(4000)] == got


# ---------------------------------------------------------------------------- crash detection, judging


class _Mission:
    def __init__(self, h=2.0):
        self._h = h

    def first_airborne_goto(self):
        from sitl.campaign.script import GotoEvent

        return GotoEvent(t_s=1.0, position_ned_m=(0.0, 0.0, -self._h))

    def landing_time_s(self):
        return 10.0


def _state(x=0.0, y=0.0, z=0.0, roll_deg=0.0):
    a = math.radians(roll_deg) / 2
    return (x, y, z, 0, 0, 0, math.cos(a), math.sin(a), 0.0, 0.0, 0, 0, 0)


def test_crash_monitor_kinds():
    crash = CrashConfig(geofence_min_ned_m=(-5, -5, -10), geofence_max_ned_m=(5, 5, 1))
    m = CrashMonitor(_Mission(), crash)
    assert not m.update(0.5, _state(z=0.0))  # on the ground before take-off: fine
    assert not m.update(2.0, _state(z=-1.9))  # airborne window opens (≥ 90 % of 2 m)
    assert not m.update(3.0, _state(z=-0.5, roll_deg=59.0))
    assert m.update(3.5, _state(z=-0.005)) and m.crash == "ground" and m.crash_t_s == 3.5
    assert m.altitude_margin_m == pytest.approx(0.005) and m.max_tilt == pytest.approx(59.0)
    m = CrashMonitor(_Mission(), crash)
    assert m.update(0.5, _state(z=-1.0, roll_deg=61.0)) and m.crash == "attitude"
    m = CrashMonitor(_Mission(), crash)
    assert m.update(0.5, _state(x=5.5, z=-1.0)) and m.crash == "flyaway"
    m = CrashMonitor(_Mission(), crash)
    assert not m.update(0.5, _state(z=-1.0)) and m.altitude_margin_m == 0.0  # never reached: no margin


def test_judge_limits_and_nan_fails():
    th = Thresholds(max_tilt_deg=10.0, min_altitude_margin_m=1.0, max_failsafes=0)
    base = dict(max_tilt_deg=9.9, min_altitude_margin_m=1.0, failsafes=0, crash="")
    assert judge(base, th)["pass"]
    assert not judge({**base, "max_tilt_deg": 10.1}, th)["pass_max_tilt_deg"]
    assert not judge({**base, "min_altitude_margin_m": 0.99}, th)["pass"]
    assert not judge({**base, "max_tilt_deg": math.nan}, th)["pass"]
    r = judge({**base, "crash": "ground"}, th)
    assert not r["pass_no_crash"] and not r["pass"] and r["pass_max_tilt_deg"]


# ---------------------------------------------------------------------------- flights


def test_a_lost_rotor_fails_where_the_nominal_vehicle_passes(tmp_path):
    """The pipeline can fail: rotor 1 lost at 1.5 s breaks the thresholds the nominal run meets."""
    th = THRESHOLDS
    nominal = load_spec(write_spec(tmp_path, runs=1, extra=th))
    res = fly(make_run(nominal, 0))
    assert not res.error and res.passed, (res.error, res.checks)
    assert res.metrics["crash"] == "" and res.metrics["max_tilt_deg"] < 12.0
    lost = load_spec(
        write_spec(
            tmp_path,
            runs=1,
            extra='[distributions]\nfault_rotor = { kind = "choice", values = [1] }\n'
            'fault_time_s = { kind = "choice", values = [1.5] }\n' + th,
        )
    )
    res = fly(make_run(lost, 0))
    assert not res.error
    assert not res.passed, res.metrics


def test_in_process_and_udp_runners_agree(tmp_path):
    """The in-process runner flies what the real daemon process flies over loopback UDP."""
    loaded = load_spec(
        write_spec(
            tmp_path,
            runs=1,
            extra='[distributions]\nmass_scale = { kind = "choice", values = [1.15] }\n'
            'wind_speed_m_s = { kind = "choice", values = [3.0] }\n' + THRESHOLDS,
        )
    )
    run = make_run(loaded, 0)
    a, b = fly(run, runner="inproc"), fly(run, runner="udp")
    assert not a.error and not b.error, (a.error, b.error)
    for k in (
        "take_off_overshoot_pct",
        "take_off_final_error_m",
        "x_p0_3_m_coupling_m",
        "max_tilt_deg",
        "min_altitude_margin_m",
        "max_coupling_deg",
    ):
        assert a.metrics[k] == pytest.approx(b.metrics[k], rel=2e-3, abs=1e-5), k  # UDP: wall-clock heartbeats
    assert a.metrics["take_off_settling_s"] == pytest.approx(b.metrics["take_off_settling_s"], abs=0.0081)
    assert a.checks == b.checks


def _table_bytes(out: Path) -> bytes:
    return (out / TABLE).read_bytes()


def test_serial_local_pool_and_dask_give_the_same_table(tmp_path):
    from distributed import Client, LocalCluster

    loaded = load_spec(write_spec(tmp_path, runs=4))
    s1 = run_campaign(loaded, tmp_path / "serial", workers=1, progress=False)
    s2 = run_campaign(loaded, tmp_path / "pool", workers=2, progress=False)
    with (
        LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
        ) as cluster,
        Client(cluster) as client,
    ):
        s3 = run_campaign(loaded, tmp_path / "dask", client=client, progress=False)
    assert s1["complete"] and s2["complete"] and s3["complete"]
    assert "serial" in s1["engine"] and "local pool" in s2["engine"] and "dask" in s3["engine"]
    ref = _table_bytes(tmp_path / "serial")
    assert _table_bytes(tmp_path / "pool") == ref
    assert _table_bytes(tmp_path / "dask") == ref
    t = read_table(tmp_path / "serial" / TABLE)
    assert t["run"] == [0, 1, 2, 3] and t["seed"] == [run_seed(11, i) for i in range(4)]
    assert all(e == "" for e in t["error"]), t["error"]
    assert len(set(t["mass_scale"])) == 4  # every run its own sample
    assert (tmp_path / "serial" / "summary.md").read_text().startswith("# Campaign")
    assert (tmp_path / "serial" / "plots" / "metrics.png").stat().st_size > 1000


def test_interrupted_campaign_resumes_to_the_same_table(tmp_path):
    loaded = load_spec(write_spec(tmp_path, runs=3))
    full = tmp_path / "full"
    run_campaign(loaded, full, workers=1, progress=False)
    part = tmp_path / "part"
    s = run_campaign(loaded, part, workers=1, progress=False, limit=1)
    assert not s["complete"] and len(read_table(part / TABLE)["run"]) == 1
    with open(part / TABLE, "a") as fh:  # an interruption in the middle of writing a row
        fh.write("1,12345,0.97")
    s = run_campaign(loaded, part, workers=1, progress=False)
    assert s["complete"]
    assert _table_bytes(part) == _table_bytes(full)
    other = load_spec(write_spec(tmp_path / "x" if (tmp_path / "x").mkdir() is None else tmp_path, runs=3, seed=12))
    with pytest.raises(ConfigError):  # another campaign into the same directory is refused
        run_campaign(other, part, workers=1, progress=False)


def test_progress_into_a_file_is_a_few_lines_not_one_per_redraw(tmp_path, capsys):
    """stderr not a terminal (nohup, CI, systemd): the bar writes at most every
    PIPE_PROGRESS_S, so 3 runs give the opening and closing states only."""
    import sitl.campaign.cli as campaign_cli

    loaded = load_spec(write_spec(tmp_path, runs=3))
    run_campaign(loaded, tmp_path / "o", workers=1, progress=True)
    err = capsys.readouterr().err
    assert "3/3" in err, err  # the bar did run and finish
    assert err.count("run/s") + err.count("s/run") <= 2, err
    assert campaign_cli.PIPE_PROGRESS_S >= 10.0


def test_replay_flies_the_tables_run_with_plots_and_logs(tmp_path, capsys):
    loaded = load_spec(write_spec(tmp_path, runs=2))
    run_campaign(loaded, tmp_path / "o", workers=1, progress=False)
    t = read_table(tmp_path / "o" / TABLE)
    seed = t["seed"][1]
    assert replay(loaded, seed, tmp_path / "o") == 0
    rec = tmp_path / "o" / f"replay-{seed}"
    for name in ("dofs.png", "rotors.png", "flight.tlog", "ticks.csv", "sim.csv"):
        assert (rec / name).stat().st_size > 0, name
    again = fly(make_run(loaded, seed=seed))
    for k in ("max_tilt_deg", "min_altitude_margin_m", "take_off_overshoot_pct", "saturated_ticks"):
        assert again.metrics[k] == t[k][1], k
    assert str(seed) in capsys.readouterr().out


# ---------------------------------------------------------------------------- statistics


def test_rank_biserial_matches_pairwise_definition():
    rng = np.random.default_rng(4)
    x = np.round(rng.normal(size=80), 1)  # ties on purpose
    failed = rng.random(80) < 0.3
    xf, xp = x[failed], x[~failed]
    pairs = [(1.0 if a > b else 0.5 if a == b else 0.0) for a in xf for b in xp]
    assert rank_biserial(x, failed) == pytest.approx(2 * np.mean(pairs) - 1)
    assert point_biserial(x, failed) == pytest.approx(np.corrcoef(x, failed)[0, 1])
    assert list(average_ranks(np.array([3.0, 1.0, 3.0, 2.0]))) == [3.5, 1.0, 3.5, 2.0]
    assert math.isnan(rank_biserial(x, np.zeros(80, dtype=bool)))


def test_summary_finds_the_parameter_that_drives_failure(tmp_path):
    loaded = load_spec(write_spec(tmp_path))
    rng = np.random.default_rng(0)
    n = 300
    table = {"run": list(range(n)), "seed": list(range(n)), "error": [""] * n, "crash": [""] * n}
    for c in ("mass_scale", "k1_scale", "wind_speed_m_s", "feedback_drop_rate"):
        table[c] = list(rng.uniform(0, 1, n))
    for c in ("max_tilt_deg", "min_altitude_margin_m", "max_overshoot_pct"):
        table[c] = [1.0] * n
    fail = np.array(table["wind_speed_m_s"]) + 0.1 * rng.normal(size=n) > 0.7
    table["max_tilt_deg"] = [20.0 if f else 5.0 for f in fail]
    table["pass_max_tilt_deg"] = [int(not f) for f in fail]
    table["pass_no_crash"] = [1] * n
    table["pass"] = [int(not f) for f in fail]
    s = summarize(table, loaded)
    assert s["association"][0][0] == "wind_speed_m_s" and s["association"][0][1] > 0.5
    assert s["per_check"]["max_tilt_deg"] == (int((~fail).sum()), n)
    assert s["worst"] and all(table["pass"][w["run"]] == 0 for w in s["worst"])


def test_dask_without_workers_is_a_clear_error(tmp_path, monkeypatch):
    from distributed import LocalCluster

    from sitl.campaign import engine

    monkeypatch.setattr(engine, "WORKER_WAIT_S", 2.0)
    loaded = load_spec(write_spec(tmp_path, runs=1))
    with LocalCluster(n_workers=0, processes=True, host="127.0.0.1", dashboard_address=None) as cluster:
        with pytest.raises(engine.EngineError, match="no Dask worker"):
            run_campaign(loaded, tmp_path / "o", scheduler=cluster.scheduler_address, progress=False)


def test_docs_list_every_parameter_and_threshold():
    from sitl.campaign.spec import PARAMETERS, CrashConfig, Thresholds

    doc = (ROOT / "docs" / "campaigns.md").read_text("utf-8")
    for name in [p.name for p in PARAMETERS] + list(Thresholds.model_fields) + list(CrashConfig.model_fields):
        assert f"`{name}`" in doc, name


def test_example_specs_load():
    for name in ("campaign-patent-hex.toml", "campaign-tilted-hex.toml"):
        loaded = load_spec(ROOT / "examples" / name)
        assert loaded.spec.runs == 1000 and loaded.mission.end_s == 20.0
        assert len(loaded.spec.sampled()) == 22


def test_could_not_fly_is_decided_by_the_true_plant():
    """A run is "could not fly" only when a mission pose is outside the perturbed plant's
    attainable set. Checked by an identity, not by the implementation: six rotors fix the hover
    Ω² uniquely, so a rotor at efficiency e must turn at Ω_nominal/√e while the others stay."""
    import dataclasses

    from hexlink.config.models import RotorFault
    from hexlink.core.frames import euler_to_quat
    from sitl import physics
    from sitl.campaign.attainable import could_not_fly, mission_poses
    from sitl.plant import plant_params

    loaded = load_spec(Path(__file__).resolve().parents[1] / "examples" / "campaign-patent-hex.toml")
    run = make_run(loaded, 0)
    nominal = dataclasses.replace(
        run,
        scenario=run.scenario.model_copy(
            update={
                "faults": (),
                "mismatch": run.scenario.mismatch.model_copy(
                    update={"mass_scale": 1.0, "thrust_coeff_scale": 1.0, "drag_coeff_scale": 1.0}
                ),
            }
        ),
        sim_overrides={},
    )
    assert could_not_fly(nominal) == "", "the nominal patent-hex holds every pose of the mission"
    assert (0.0, 10.0, 0.0) in [tuple(p) for p in mission_poses(run.mission)], "the 10° tilted hover is a pose"
    cfg = config_from_dict(run.config_dict, "base")
    q = tuple(float(c) for c in euler_to_quat(0.0, math.radians(10.0), 0.0))
    w2, _ = physics.hover_omega_squared(plant_params(cfg.vehicle, cfg.sim, nominal.scenario), q)
    k = int(np.argmax(w2))
    wmax2 = cfg.vehicle.omega_max_rad_s**2
    for margin, flyable in ((1.05, False), (0.95, True)):
        e = w2[k] / (margin * wmax2)  # the rotor then needs Ω_max·√margin
        if e > 1.0:
            continue
        weak = dataclasses.replace(
            nominal,
            scenario=nominal.scenario.model_copy(
                update={"faults": (RotorFault(time_s=5.0, rotor=k + 1, efficiency=e),)}
            ),
        )
        why = could_not_fly(weak)
        if flyable:
            assert "pitch 10°" not in why, why
        else:
            need = math.sqrt(w2[k] / e)
            assert why == f"roll 0°, pitch 10°, yaw 0°: rotor {k + 1} needs {need:.0f} rad/s > Ω_max", why

"""The robustness campaign: Monte Carlo draws of what the real vehicle may be, over the paper's four
experiments and the step suite (sim_bridge/steps.py), each flight scored by success and its errors.

A draw is a frozen `Draw`: every perturbation's value for one flight, drawn from its own seeded
generator `SeedSequence([seed, crc32(case), k])`, so draw k of seed S of a case is always the same
flight, whatever else the campaign flies and however many processes fly it. The ranges (`RANGES`,
issue 11):

- airframe: mass ×0.8–1.2, k_f ×0.9–1.1, inertia ×0.75–1.25 (uniform), CoG offset up to 10 mm in
  any direction (uniform in the ball), rotor time constants ×0.5–2 (log-uniform), rotor drag ×0–3;
- sensing: mocap latency 0–30 ms, mocap noise ×1–3, dropouts (0–0.5 % of frames start one,
  20–100 ms long);
- actuation: ESC refresh 50, 400 or 490 Hz with a random phase and 1 µs pulses
  (sim_bridge/actuation.py); the fold servo at half speed in half the draws;
- timing: ticks late by up to one period (uniform per tick, the bound drawn 0–1 period), 0–2 loop
  stalls of 10–60 ms (below the board's 75 ms motor watchdog) at a random time of the flight;
- wind: 0–3 m/s from a random horizontal direction, gusts of 0–30 % of it (σ).

The experiments' airframe is their world file's (deploy/worlds/*.toml); a draw scales and offsets
it. The step suite's is the nominal one. Success (issue 11's definition) of an experiment: it
finishes with no contact, no failsafe above warn and no disarm in the air (so no terminate), and
does what it is for (grasped and released; through the gap); of a step: its own score
(sim_bridge/steps.py). Apart from success, every experiment's flight is scored against the bounds
that tests/test_scenarios.py holds it to at nominal (`BOUNDS`): `within_bounds` and the error
distributions say how far a perturbed airframe strays from them.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
import zlib
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion import vehicle as vm
from companion.control.gains import ControlGains
from companion.safety import Action
from sim_bridge.config import AeroConfig, EscConfig, LoopStall, LoopTiming, MocapConfig, PlantConfig
from sim_bridge.scenarios import SCENARIOS, load_scenario, run_scenario
from sim_bridge.steps import STEP_CASES, StepCase, describe_failure, run_step

CASES = SCENARIOS + ("steps",)
MAX_N = 10_000
MAX_JOBS = 64
ESC_RATES_HZ = (50.0, 400.0, 490.0)
_MOCAP = MocapConfig()
RANGES = {
    "mass_scale": (0.8, 1.2), "thrust_scale": (0.9, 1.1), "inertia_scale": (0.75, 1.25), "cog_offset_m": 0.010,
    "motor_tau_scale": (0.5, 2.0), "rotor_drag_scale": (0.0, 3.0), "mocap_latency_s": (0.0, 0.030),
    "mocap_noise_scale": (1.0, 3.0), "dropout_probability": (0.0, 0.005), "dropout_duration_s": (0.02, 0.10),
    "esc_refresh_hz": ESC_RATES_HZ, "pulse_step_us": 1.0, "servo_speed_scale": (1.0, 0.5),
    "late_max_periods": (0.0, 1.0), "stalls": (0, 2), "stall_s": (0.010, 0.060), "wind_m_s": (0.0, 3.0),
    "gust_fraction": (0.0, 0.3),
}
# When a stall may come (simulated seconds from the start of the run: the vehicle is in the air
# from about 2 s; the experiments end at about 25–30 s, a step flight at about 15 s).
STALL_WINDOW_S = {"hover-morph": (4.0, 26.0), "circle-morph": (4.0, 26.0), "grasp": (4.0, 23.0),
                  "traverse-gap": (4.0, 15.0), "steps": (4.0, 14.0)}
# tests/test_scenarios.py: the experiments' bounds (metric, "max" or "min", bound).
BOUNDS = {
    "hover-morph": (("max_pos_err_m", "max", 0.03),),
    "circle-morph": (("max_track_err_m", "max", 0.05), ("rms_track_err_m", "max", 0.02)),
    "grasp": (("alt_err_peak_m", "max", 0.10), ("alt_settle_grasp_s", "max", 2.0), ("alt_settle_release_s", "max", 2.0),
              ("max_xy_err_m", "max", 0.05), ("mass_estimate_err", "max", 0.05)),
    "traverse-gap": (("contacts", "max", 0), ("min_clearance_m", "min", 0.03)),
}
FLAGS = {"grasp": ("grasped", "released"), "traverse-gap": ("passed",)}
LOW_IS_BAD = ("min_clearance_m",)
# The errors whose distribution the report shows, per case.
ERRORS = {
    "hover-morph": ("max_pos_err_m", "rms_pos_err_m"), "circle-morph": ("max_track_err_m", "rms_track_err_m"),
    "grasp": ("alt_err_peak_m", "max_xy_err_m", "mass_estimate_err"), "traverse-gap": ("min_clearance_m",),
    "steps": ("final_err_m", "max_err_hold_m", "rms_err_hold_m", "overshoot_pct", "speed_excess_pct", "settle_s"),
}


@dataclass(frozen=True, slots=True)
class Draw:
    """Every perturbation of one flight (see the module docstring for the ranges)."""

    case: str
    seed: int  # the campaign's seed S
    k: int  # the draw's index
    plant_seed: int  # the simulator's noise (sim_bridge/noise.py)
    mass_scale: float = 1.0
    thrust_scale: float = 1.0
    inertia_scale: float = 1.0
    cog_offset_c_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    motor_tau_scale: float = 1.0
    rotor_drag_scale: float = 1.0
    mocap_latency_s: float = _MOCAP.latency_s
    mocap_noise_scale: float = 1.0
    dropout_probability: float = 0.0
    dropout_duration_s: float = _MOCAP.dropout_duration_s
    esc_refresh_hz: float = 0.0
    pulse_step_us: float = 0.0
    servo_speed_scale: float = 1.0
    late_max_s: float = 0.0
    stalls: tuple[tuple[float, float], ...] = ()  # (at_s, duration_s)
    wind_w_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_m_s: float = 0.0
    step_case: str = ""  # the step suite's case this draw flies ("" for an experiment)

    @property
    def label(self) -> str:
        return f"{self.case}:{self.k}"

    def params(self) -> dict:
        return dataclasses.asdict(self)


def check_case(case: str) -> str:
    if case not in CASES:
        raise ValueError(f"unknown campaign case '{case}'; choose one of {', '.join(CASES)}")
    return case


def _generator(case: str, seed: int, k: int) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, zlib.crc32(case.encode()), k])))


def draw(case: str, seed: int, k: int, loop_period_s: float = 1.0 / 400.0) -> Draw:
    """Draw k of seed `seed` for `case`: always the same values."""
    check_case(case)
    if k < 0:
        raise ValueError(f"a draw's index must not be negative, got {k}")
    rng = _generator(case, seed, k)
    u = rng.uniform
    r = RANGES
    direction = rng.standard_normal(3)
    direction /= np.linalg.norm(direction)
    cog = direction * r["cog_offset_m"] * u() ** (1.0 / 3.0)
    lo, hi = r["motor_tau_scale"]
    tau = math.exp(u(math.log(lo), math.log(hi)))
    n_stalls = int(rng.integers(r["stalls"][0], r["stalls"][1] + 1))
    window = STALL_WINDOW_S[case]
    stalls = tuple(sorted((round(float(u(*window)), 3), round(float(u(*r["stall_s"])), 4)) for _ in range(n_stalls)))
    wind_speed, heading = u(*r["wind_m_s"]), u(0.0, 2.0 * math.pi)
    values = dict(
        plant_seed=int(rng.integers(0, 2**31 - 1)), mass_scale=u(*r["mass_scale"]), thrust_scale=u(*r["thrust_scale"]),
        inertia_scale=u(*r["inertia_scale"]), cog_offset_c_m=tuple(float(c) for c in cog), motor_tau_scale=tau,
        rotor_drag_scale=u(*r["rotor_drag_scale"]), mocap_latency_s=u(*r["mocap_latency_s"]),
        mocap_noise_scale=u(*r["mocap_noise_scale"]), dropout_probability=u(*r["dropout_probability"]),
        dropout_duration_s=u(*r["dropout_duration_s"]), esc_refresh_hz=float(rng.choice(r["esc_refresh_hz"])),
        pulse_step_us=r["pulse_step_us"], servo_speed_scale=float(rng.choice(r["servo_speed_scale"])),
        late_max_s=u(*r["late_max_periods"]) * loop_period_s, stalls=stalls,
        wind_w_m_s=(wind_speed * math.cos(heading), wind_speed * math.sin(heading), 0.0),
        gust_std_m_s=wind_speed * u(*r["gust_fraction"]))
    values = {key: float(v) if isinstance(v, (np.floating, float)) else v for key, v in values.items()}
    suite = tuple(STEP_CASES)
    return Draw(case, seed, k, step_case=suite[k % len(suite)] if case == "steps" else "", **values)


def nominal(case: str, seed: int = 0, k: int = 0, **changes) -> Draw:
    """A draw with no perturbation (the defaults of PlantConfig), with `changes` applied."""
    check_case(case)
    suite = tuple(STEP_CASES)
    return dataclasses.replace(Draw(case, seed, k, seed, step_case=suite[k % len(suite)] if case == "steps" else ""),
                               **changes)


def plant_config(d: Draw, base: PlantConfig | None = None) -> PlantConfig:
    """The simulator's settings for a draw, on top of `base` (an experiment's world airframe)."""
    base = base or PlantConfig()
    mm = base.mismatch
    mismatch = dataclasses.replace(
        mm, mass_scale=mm.mass_scale * d.mass_scale, thrust_scale=mm.thrust_scale * d.thrust_scale,
        inertia_scale=mm.inertia_scale * d.inertia_scale,
        cog_offset_c_m=tuple(a + b for a, b in zip(mm.cog_offset_c_m, d.cog_offset_c_m)),
        motor_tau_scale=mm.motor_tau_scale * d.motor_tau_scale, servo_speed_scale=mm.servo_speed_scale * d.servo_speed_scale)
    aero: AeroConfig = base.aero
    aero = dataclasses.replace(aero, rotor_drag_coeff_n_per_rad_m=aero.rotor_drag_coeff_n_per_rad_m * d.rotor_drag_scale,
                               wind_mean_w_m_s=d.wind_w_m_s, wind_gust_std_m_s=d.gust_std_m_s)
    mocap = dataclasses.replace(base.mocap, latency_s=d.mocap_latency_s,
                                position_noise_m=base.mocap.position_noise_m * d.mocap_noise_scale,
                                attitude_noise_rad=base.mocap.attitude_noise_rad * d.mocap_noise_scale,
                                dropout_probability=d.dropout_probability, dropout_duration_s=d.dropout_duration_s)
    loop = LoopTiming(d.late_max_s, tuple(LoopStall(at, duration) for at, duration in d.stalls))
    return dataclasses.replace(base, seed=d.plant_seed, mismatch=mismatch, aero=aero, mocap=mocap,
                               esc=EscConfig(d.esc_refresh_hz, d.pulse_step_us), loop=loop)


def vehicle_params(d: Draw) -> vm.VehicleParams:
    """The vehicle model the flight core is configured with for draw `d`: the nominal one, with the
    draw's ESC refresh (the operator sets the ESCs' rate, `rotor.esc_refresh_hz`; the controller's
    actuation prediction uses it). Everything else stays the model's: the mismatches are unknown."""
    params = vm.VehicleParams()
    if d.esc_refresh_hz > 0.0:
        params = dataclasses.replace(params, rotor=dataclasses.replace(params.rotor, esc_refresh_hz=d.esc_refresh_hz))
    return params


def scenario_verdict(name: str, metrics: dict, watch) -> tuple[list[str], list[str]]:
    """(why the flight failed, the nominal bounds it missed): both [] for a flight that succeeded
    within every bound."""
    reasons = []
    if watch is not None and watch.worst > Action.WARN:
        reasons.append(f"failsafe {watch.failsafe} at {watch.worst_at_s:.2f} s ({'; '.join(watch.worst_reasons)})")
    if watch is not None and watch.disarmed_in_air_s is not None:
        reasons.append(f"disarmed in the air at {watch.disarmed_in_air_s:.2f} s")
    if metrics.get("contacts"):
        reasons.append(f"{metrics['contacts']} contacts")
    for flag in FLAGS.get(name, ()):
        if not metrics.get(flag):
            reasons.append(f"not {flag}")
    missed = []
    for key, kind, bound in BOUNDS[name]:
        value = metrics.get(key)
        bad = value is None or (isinstance(value, float) and math.isnan(value)) or \
            (value > bound if kind == "max" else value < bound)
        if bad:
            missed.append(f"{key} {value if value is None else round(value, 4)} ({'≤' if kind == 'max' else '≥'} {bound})")
    return reasons, missed


def _clean(value):
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


def fly(d: Draw, controller: str = "asmc", gains: ControlGains | None = None) -> dict:
    """Fly one draw; a record (plain JSON) with its success, metrics, failure and parameters."""
    start, cpu = time.perf_counter(), time.process_time()
    try:
        if d.case == "steps":
            result = run_step(d.step_case, controller, d.plant_seed, plant_config=plant_config(d), gains=gains,
                              params=vehicle_params(d))
            metrics, reasons, sim_s = result.metrics, [], result.sim_s
            if not result.success:
                reasons = [metrics.get("failure") or describe_failure(metrics) or "failed"]
        else:
            _, world = load_scenario(d.case)
            result = run_scenario(d.case, controller, d.plant_seed, gains=gains, params=vehicle_params(d),
                                  plant_config=plant_config(d, PlantConfig(mismatch=world.mismatch)))
            metrics, sim_s = dict(result.metrics), result.sim_s
            reasons, missed = scenario_verdict(d.case, metrics, result.watch)
            metrics.update(result.watch.summary())
            metrics["within_bounds"] = not reasons and not missed
            metrics["bounds_missed"] = "; ".join(missed)
    except Exception as exc:  # a flight that cannot finish is a failed draw, not a failed campaign
        metrics, reasons, sim_s = {}, [f"{type(exc).__name__}: {exc}"], math.nan
    return _clean({"case": d.case, "k": d.k, "label": d.label, "step_case": d.step_case, "success": not reasons,
                   "failure": "; ".join(reasons), "metrics": metrics, "sim_s": sim_s,
                   "wall_s": round(time.perf_counter() - start, 3), "cpu_s": round(time.process_time() - cpu, 3),
                   "draw": d.params()})


def _fly_args(args) -> dict:
    return fly(*args)


def run_many(draws: list[Draw], jobs: int = 1, controller: str = "asmc", gains: ControlGains | None = None,
             progress=None) -> list[dict]:
    """Fly every draw (`jobs` processes); the records in the draws' order."""
    if not 1 <= jobs <= MAX_JOBS:
        raise ValueError(f"--jobs must be within 1 and {MAX_JOBS}, got {jobs}")
    work = [(d, controller, gains) for d in draws]
    if jobs == 1:
        out = []
        for args in work:
            out.append(_fly_args(args))
            if progress:
                progress(out[-1])
        return out
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        out = []
        for record in pool.map(_fly_args, work, chunksize=1):
            out.append(record)
            if progress:
                progress(record)
        return out


def campaign_draws(cases: tuple[str, ...], n: int, seed: int) -> list[Draw]:
    if not 1 <= n <= MAX_N:
        raise ValueError(f"--n must be within 1 and {MAX_N} draws per case, got {n}")
    # Draw-major: an interrupted campaign has flown every case about equally often.
    return [draw(check_case(case), seed, k) for k in range(n) for case in cases]


def parse_replay(text: str) -> tuple[str, int]:
    """'CASE:K' → (case, k), with a clear error for anything else."""
    case, sep, k = text.rpartition(":")
    if not sep or not k.isdigit():
        raise ValueError(f"--replay wants CASE:K (e.g. circle-morph:7), got '{text}'")
    return check_case(case), int(k)


# --- one gain at a time ---------------------------------------------------------------------

GAIN_FIELDS = {
    "asmc": (("asmc", "k_p1"), ("asmc", "k_p2"), ("asmc", "lambda1"), ("asmc", "sigma1"), ("asmc", "k_zeta1"),
             ("asmc", "k_zeta2"), ("asmc", "lambda2"), ("asmc", "sigma2"), ("asmc", "gamma1_inv"),
             ("observer", "k_f"), ("observer", "k_t")),
    "pid": (("pid", "pos_p"), ("pid", "vel_p"), ("pid", "vel_i"), ("pid", "vel_d"), ("pid", "att_p"),
            ("pid", "rate_p"), ("pid", "rate_i"), ("pid", "rate_d")),
}
GAIN_SCALES = (0.5, 2.0)


def scaled_gains(section: str, name: str, scale: float, base: ControlGains | None = None) -> ControlGains:
    """`base` with one gain (every axis of it) times `scale`."""
    base = base or ControlGains()
    part = getattr(base, section)
    value = getattr(part, name)
    new = tuple(v * scale for v in value) if isinstance(value, tuple) else value * scale
    return dataclasses.replace(base, **{section: dataclasses.replace(part, **{name: new})})


def gain_sweep(controller: str, cases: tuple[StepCase, ...], jobs: int, progress=None) -> list[dict]:
    """The step suite on the nominal airframe with each gain ×0.5 and ×2 in turn (and once as shipped)."""
    fields = GAIN_FIELDS.get("pid" if controller == "pid" else "asmc")
    variants = [("shipped", 1.0, None)] + [(f"{s}.{f}", scale, scaled_gains(s, f, scale))
                                           for s, f in fields for scale in GAIN_SCALES]
    records = []
    for label, scale, gains in variants:
        draws = [dataclasses.replace(nominal("steps"), step_case=c.name) for c in cases]
        for record in run_many(draws, jobs, controller, gains):
            record.update(gain=label, scale=scale)
            records.append(record)
            if progress:
                progress(record)
    return records


def gains_markdown(records: list[dict], controller: str) -> str:
    """One row per gain and scale: flights, successes, within the limits, the steps that failed."""
    lines = [f"# One gain at a time ×0.5 and ×2 over the step suite ({controller}, nominal airframe)", "",
             "| gain | flights | success | within limits | failing steps (why) |", "|---|---|---|---|---|"]
    for label, scale in dict.fromkeys((r["gain"], r["scale"]) for r in records):
        rows = [r for r in records if r["gain"] == label and r["scale"] == scale]
        failing = "; ".join(f"{r['step_case']} ({r['failure'].split(';')[0]})" for r in rows if not r["success"])
        lines.append(f"| {label if label == 'shipped' else f'{label} ×{scale:g}'} | {len(rows)} | "
                     f"{sum(r['success'] for r in rows)} | {sum(bool(r['metrics'].get('within_limits')) for r in rows)} | {failing} |")
    return "\n".join(lines) + "\n"


# --- the report ---------------------------------------------------------------------------------


def _number(value) -> float:
    if isinstance(value, bool) or value is None:
        return math.nan
    if value == "inf":
        return math.inf
    return float(value) if isinstance(value, (int, float)) else math.nan


def summarise(records: list[dict]) -> dict:
    """Per case: flights, successes, rate, wall time per flight, and p50/p95 of its errors."""
    out = {}
    for case in sorted(dict.fromkeys(r["case"] for r in records), key=CASES.index):
        rows = [r for r in records if r["case"] == case]
        ok = sum(r["success"] for r in rows)
        # experiments: within their nominal bounds (BOUNDS); steps: within the speed and overshoot limits
        within = sum(bool(r["metrics"].get("within_limits" if case == "steps" else "within_bounds")) for r in rows)
        walls = [r["wall_s"] for r in rows]
        cpus = [r.get("cpu_s", math.nan) for r in rows]
        errors = {}
        for key in ERRORS.get(case, ()):
            values = np.array([_number(r["metrics"].get(key)) for r in rows])
            values = values[~np.isnan(values)]
            if len(values):
                # "nearest": an error that can be infinite (a settle time never reached) stays a value
                # For a clearance the bad tail is the low one: its "p95" is the value 95 % of flights kept.
                tail = 5 if key in LOW_IS_BAD else 95
                errors[key] = {"p50": float(np.percentile(values, 50, method="nearest")),
                               "p95": float(np.percentile(values, tail, method="nearest")),
                               "max": float(values.min() if key in LOW_IS_BAD else values.max())}
        out[case] = {"flights": len(rows), "success": ok, "success_rate": ok / len(rows), "within": within,
                     "wall_s_mean": float(np.mean(walls)), "wall_s_max": float(np.max(walls)),
                     "cpu_s_mean": float(np.mean(cpus)), "cpu_s_max": float(np.max(cpus)), "errors": errors}
    return out


def _fmt(value: float) -> str:
    if math.isinf(value):
        return "inf"
    return f"{value:.3g}"


def markdown(summary: dict, records: list[dict], title: str, seed: int) -> str:
    lines = [f"# {title}", "", f"Seed {seed}; {len(records)} flights. Replay a draw: `mq-sim robustness --seed {seed} "
             "--replay CASE:K`.", "", "Success: no contact, no failsafe above warn, no disarm in the air, the experiment done. "
             "Within bounds: also within the bounds the experiment is held to at nominal (a step: within its speed and "
             "overshoot limits).", "",
             "| case | flights | success | rate | within bounds | CPU s/flight (max) | errors p50 / p95 (max; for a clearance: "
             "p50 / the value 95 % of flights kept (min)) |",
             "|---|---|---|---|---|---|---|"]
    for case, s in summary.items():
        errs = "; ".join(f"{k} {_fmt(v['p50'])} / {_fmt(v['p95'])} ({_fmt(v['max'])})" for k, v in s["errors"].items())
        lines.append(f"| {case} | {s['flights']} | {s['success']} | {s['success_rate'] * 100:.0f} % | {s['within']} | "
                     f"{s['cpu_s_mean']:.2f} ({s['cpu_s_max']:.2f}) | {errs} |")
    failed = [r for r in records if not r["success"]]
    lines += ["", f"## Failed draws ({len(failed)})", ""]
    if failed:
        lines += ["| draw | step | why | parameters |", "|---|---|---|---|"]
        for r in failed:
            d = r["draw"]
            params = ", ".join(f"{k}={_short(v)}" for k, v in d.items() if k not in ("case", "seed", "k", "step_case"))
            lines.append(f"| {r['label']} | {r.get('step_case') or ''} | {r['failure']} | {params} |")
    return "\n".join(lines) + "\n"


def _short(value) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_short(v) for v in value) + "]"
    return str(value)


def figure(summary: dict, records: list[dict], path: Path, title: str) -> None:
    """Success rate per case, and the distribution of each case's main errors."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = list(summary)
    panels = [(case, key) for case in cases for key in ERRORS.get(case, ())[:2] if key in summary[case]["errors"]]
    cols = 3
    rows = 1 + math.ceil(len(panels) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.0 * rows), squeeze=False)
    ax = axes[0][0]
    rates = [summary[c]["success_rate"] * 100 for c in cases]
    ax.bar(range(len(cases)), rates, color=["tab:green" if r == 100 else "tab:red" for r in rates])
    ax.set_xticks(range(len(cases)), cases, rotation=30, ha="right", fontsize=8)
    for x, case in enumerate(cases):
        ax.text(x, 2, f"{summary[case]['success']}/{summary[case]['flights']}", ha="center", fontsize=8, color="white")
    ax.set_ylim(0, 105)
    ax.set_ylabel("success %")
    ax.set_title("success rate")
    for a in axes[0][1:]:
        a.axis("off")
    for index, (case, key) in enumerate(panels):
        a = axes[1 + index // cols][index % cols]
        values = np.array([_number(r["metrics"].get(key)) for r in records if r["case"] == case])
        values = values[np.isfinite(values)]
        bins = min(30, max(5, len(values) // 3))
        positive = values[values > 0.0]
        if len(positive) == len(values) and len(values) and positive.max() > 30.0 * positive.min():
            # errors over decades (a crash among millimetres): log bins, so both show
            a.set_xscale("log")
            bins = np.geomspace(positive.min(), positive.max() * 1.0001, bins + 1)
        a.hist(values, bins=bins, color="tab:blue")
        for k, _, bound in BOUNDS.get(case, ()):
            if k == key:
                a.axvline(bound, color="tab:red", ls="--", label="bound")
        a.set_title(f"{case}: {key}", fontsize=9)
    for index in range(len(panels), (rows - 1) * cols):
        axes[1 + index // cols][index % cols].axis("off")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_report(records: list[dict], out: Path, seed: int, title: str = "Robustness campaign",
                 stem: str = "robustness") -> dict:
    """robustness.json, robustness.md and robustness.png under `out`; returns the summary."""
    out.mkdir(parents=True, exist_ok=True)
    summary = summarise(records)
    (out / f"{stem}.json").write_text(json.dumps({"seed": seed, "summary": summary, "flights": records}, indent=1))
    (out / f"{stem}.md").write_text(markdown(summary, records, title, seed))
    figure(summary, records, out / f"{stem}.png", title)
    return summary

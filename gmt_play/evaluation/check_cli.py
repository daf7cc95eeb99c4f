"""`gmt-play check`: a hardware-readiness verdict for a policy (or two, side by side).

Every clip runs at the policy's training-like setting (its own physics step and robot model), at a
validation setting (1 kHz physics, mesh collision when meshes are available) and across robustness
sweeps; jobs go through the eval runner (gmt_play/evaluation/runner.py) in parallel workers. The
metrics are check_metrics.py, the verdicts check_verdict.py, the report check_report.py.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

# Default sweep ranges: the GMT paper's domain randomisation where it has one (friction 0.1-2.0, base
# mass ±3 kg, pushes up to 1 m/s, motor strength 0.8-1.2, delay up to 20 ms), narrowed at the slippery
# end; PD gains ±20 %; sensor noise 1x and 2x mjlab's training noise (runner.SENSOR_NOISE).
SWEEP_RANGES: dict[str, tuple[float, float]] = {
    "friction": (0.3, 1.5),
    "mass": (-3.0, 3.0),
    "push": (0.5, 1.0),
    "delay": (0.01, 0.02),
    "motor": (0.8, 1.2),
    "kp": (0.8, 1.2),
    "kd": (0.8, 1.2),
    "noise": (1.0, 2.0),
}
# Where the nominal run sits on each sweep's axis (friction: the model's foot friction, read from it).
NOMINAL_VALUE = {"mass": 0.0, "push": 0.0, "delay": 0.0, "motor": 1.0, "kp": 1.0, "kd": 1.0, "noise": 0.0}
VALIDATION_DT = 0.001
POLICY_FILES = (".onnx", ".pt", ".ts", ".jit")


# --- command line -------------------------------------------------------------------------------


class _PolicyArg(argparse.Action):
    """--policy starts a policy entry; --config / --spec belong to the --policy before them (the first
    one when they come before every --policy)."""

    metavar_key = "policy"  # which entry field the flag sets (subclasses: config, spec)

    def __call__(self, parser, namespace, values, option_string=None):
        entries = list(getattr(namespace, "policy_entries", None) or [])
        pending = dict(getattr(namespace, "policy_pending", None) or {})
        key = self.metavar_key
        if key == "policy":
            entries.append({"policy": values, "config": pending.pop("config", None), "spec": pending.pop("spec", None)})
        elif entries:
            if entries[-1][key] is not None:
                parser.error(f"--{key} given twice for --policy {entries[-1]['policy']}")
            entries[-1][key] = values
        else:
            if key in pending:
                parser.error(f"--{key} given twice before the first --policy")
            pending[key] = values
        namespace.policy_entries = entries
        namespace.policy_pending = pending


def _policy_action(key: str):
    return type(f"_PolicyArg_{key}", (_PolicyArg,), {"metavar_key": key})


def register(sub) -> None:
    from gmt_play.sim.cli import add_policy_args

    p = sub.add_parser(
        "check", conflict_handler="resolve",
        help="hardware-readiness check of a policy (or two): limits, smoothness, contacts, sim-to-sim gap, sweeps",
    )  # fmt: skip
    add_policy_args(p)
    # The same policy flags as eval, repeatable: two --policy values are compared side by side.
    p.add_argument("--policy", action=_policy_action("policy"), dest="policy_entries", required=True, metavar="FILE",
                   help="ONNX or TorchScript policy file (or a folder holding one); twice to compare two")  # fmt: skip
    p.add_argument("--config", action=_policy_action("config"), dest="policy_entries", metavar="CONFIG",
                   help="policy config of the --policy before it: built-in name (gmt, mjlab) or TOML/JSON file")  # fmt: skip
    p.add_argument("--spec", action=_policy_action("spec"), dest="policy_entries", metavar="SPEC",
                   help="observation spec of the --policy before it: built-in name or TOML/JSON file")  # fmt: skip
    p.add_argument("--motions", nargs="*", default=[], help="motion files, folders or manifests")
    p.add_argument("--out", required=True, help="output folder: check.json, check.html and its PNG plots")
    p.add_argument("--workers", type=int, default=1, help="parallel worker processes")
    p.add_argument("--thresholds", default=None, help="TOML file overriding check_thresholds.toml")
    p.add_argument("--duration", type=float, default=None, help="cap each clip at this many seconds")
    p.add_argument("--sweeps", default="all", help="comma-separated sweeps to run (all, none, or names)")
    p.add_argument("--sweep-points", type=int, default=2, help="settings per sweep over its default range")
    p.add_argument("--sweep", nargs="*", default=[], help="name=start:stop:count: a sweep's own range and count")
    p.add_argument("--meshes", default=None, help="G1 STL folder for the validation model's mesh collision")
    p.add_argument("--validation-xml", default=None, help="robot MJCF for the validation setting")
    p.add_argument("--validation-dt", type=float, default=VALIDATION_DT, help="validation physics step (s)")
    p.add_argument("--seed", type=int, default=0, help="seed of the sensor noise")
    p.add_argument("--failure-frame", choices=["local", "global"], default="local",
                   help="tracking failure measured root-relative (as E_mpkpe) or in the world")  # fmt: skip
    p.set_defaults(func=_check, policy_entries=None, policy_pending=None)


# --- the plan: settings x clips, per policy -------------------------------------------------------


@dataclass
class Setting:
    name: str  # "nominal", "validation" or "friction=0.3"
    sweep: str | None = None
    value: float | None = None
    physics_dt: float | None = None
    robot_xml: str | None = None
    analyse: bool = False


@dataclass
class PolicyPlan:
    label: str  # "A", "B"
    policy: str
    config: str | None
    spec: str | None
    kind: str
    control_dt: float
    physics_dt: float
    validation_dt: float
    models: dict = field(default_factory=dict)  # setting -> ModelNote as a dict
    nominal_values: dict = field(default_factory=dict)  # sweep -> where the nominal run sits on its axis


def resolve_policy(path: str) -> str:
    """A policy file; a folder stands for the one policy file inside it."""
    p = Path(path)
    if p.is_dir():
        found = sorted(f for f in p.iterdir() if f.suffix in POLICY_FILES and f.is_file())
        if len(found) != 1:
            raise FileNotFoundError(
                f"--policy {path}: a folder must hold exactly one policy file ({', '.join(POLICY_FILES)}), "
                f"found {[f.name for f in found]}"
            )
        return str(found[0])
    return str(p)


def sweep_values(names: str, points: int, explicit: list[str]) -> dict[str, list[float]]:
    """The values of every sweep to run: defaults over SWEEP_RANGES with `points` each, and
    `--sweep name=start:stop:count` ranges (eval's syntax) over them."""
    import numpy as np

    from gmt_play.evaluation.runner import parse_sweep

    if names.strip() in ("", "none"):
        chosen: list[str] = []
    elif names.strip() == "all":
        chosen = list(SWEEP_RANGES)
    else:
        chosen = [n.strip() for n in names.split(",") if n.strip()]
        unknown = [n for n in chosen if n not in SWEEP_RANGES]
        if unknown:
            raise ValueError(f"--sweeps: unknown sweep {unknown[0]!r}; known: {', '.join(SWEEP_RANGES)}, all, none")
    if points < 1 and chosen:
        raise ValueError(f"--sweep-points must be at least 1, got {points}")
    out = {n: [float(v) for v in np.linspace(*SWEEP_RANGES[n], points)] for n in chosen}
    for name, values in parse_sweep(explicit).items():
        out[name] = [float(v) for v in values]
    return {n: out[n] for n in SWEEP_RANGES if n in out}  # a fixed order


def settings_for(plan: PolicyPlan, sweeps: dict[str, list[float]], validation_xml: str | None) -> list[Setting]:
    out = [
        Setting("nominal", analyse=True),
        Setting("validation", physics_dt=plan.validation_dt, robot_xml=validation_xml, analyse=True),
    ]
    for name, values in sweeps.items():
        for v in values:
            if name in NOMINAL_VALUE and math.isclose(v, NOMINAL_VALUE[name], abs_tol=1e-12):
                continue  # the nominal run is this point
            out.append(Setting(f"{name}={v:g}", sweep=name, value=v))
    return out


def validation_step(control_dt: float, wanted: float) -> float:
    """The largest physics step at most `wanted` that divides the control period."""
    return control_dt / math.ceil(control_dt / wanted - 1e-9)


def _foot_friction(model) -> float | None:
    """The sliding friction of the feet's contacts: their collision geoms' (they win the mix by priority
    in the built-in G1; otherwise MuJoCo takes the larger of the two geoms', so the floor's counts too)."""
    import numpy as np

    from gmt_play.evaluation.runner import FOOT_BODIES

    feet = [model.body(b).id for b in FOOT_BODIES]
    geoms = [
        g
        for g in range(model.ngeom)
        if model.geom_bodyid[g] in feet and (model.geom_contype[g] or model.geom_conaffinity[g])
    ]
    if not geoms:
        return None
    floor = [g for g in range(model.ngeom) if model.geom_bodyid[g] == 0]
    prio = max(int(model.geom_priority[g]) for g in geoms)
    friction = float(np.max(model.geom_friction[geoms, 0]))
    if floor and prio <= max(int(model.geom_priority[g]) for g in floor):
        friction = max(friction, float(np.max(model.geom_friction[floor, 0])))
    return friction


def plan_policy(label: str, entry: dict, args, out: Path) -> tuple[PolicyPlan, str | None]:
    """Load the policy once here (its config decides the settings) and make the validation model."""
    from gmt_play.evaluation.check_models import describe_model, find_meshes, write_validation_model
    from gmt_play.policy.load import load_policy
    from gmt_play.sim.loop import build_robot

    path = resolve_policy(entry["policy"])
    loaded = load_policy(path, entry["config"], entry["spec"])
    cfg = loaded.config
    plan = PolicyPlan(label, path, entry["config"], entry["spec"], loaded.kind, cfg.control_dt, cfg.physics_dt,
                      validation_step(cfg.control_dt, args.validation_dt))  # fmt: skip
    robot = build_robot(loaded, args.robot_xml)
    plan.models["nominal"] = describe_model(robot.model, args.robot_xml or "built-in", args.robot_xml).__dict__
    plan.nominal_values = {**NOMINAL_VALUE, "friction": _foot_friction(robot.model)}
    validation_xml: str | None
    if args.validation_xml:
        validation_xml, source = args.validation_xml, args.validation_xml
    elif args.robot_xml:
        validation_xml, source = args.robot_xml, f"{args.robot_xml} (the --robot-xml model; no mesh variant made)"
    else:
        meshes = find_meshes(args.meshes)
        if meshes is None:
            validation_xml, source = None, "built-in (no G1 meshes found: --meshes, $GMT_PLAY_G1_MESHES)"
        else:
            validation_xml = str(write_validation_model(out / "models", cfg.robot_variant, cfg.preset, meshes))
            source = f"built-in, mesh collision from {meshes}"
    vrobot = build_robot(loaded, validation_xml)
    plan.models["validation"] = describe_model(vrobot.model, source, validation_xml).__dict__
    return plan, validation_xml


def _clip_seconds(motion: str | None, fps: float | None, cap: float | None) -> float:
    """A clip's length for the ETA's weights (1 s when it cannot be read here: the worker will say why)."""
    seconds = 1.0
    if motion is not None:
        try:
            from gmt_play.motion.io import load_motion

            seconds = float(load_motion(motion, fps=fps).duration)
        except Exception:
            pass
    return min(seconds, cap) if cap else seconds


# --- progress -------------------------------------------------------------------------------------


class Progress:
    """One line per finished run with a bar, the rate and an ETA weighted by each run's physics steps."""

    def __init__(self, costs: list[list[float]], labels: list[str]):
        self.costs, self.labels = costs, labels
        self.total_cost = sum(sum(c) for c in costs)
        self.total = sum(len(c) for c in costs)
        self.done, self.done_cost, self.part = 0, 0.0, 0
        self.start = time.perf_counter()

    def __call__(self, result, done: int, total: int) -> None:
        self.done += 1
        self.done_cost += self.costs[self.part][result.index]
        el = time.perf_counter() - self.start
        share = self.done_cost / self.total_cost
        eta = el * (1 - share) / max(share, 1e-9)
        bar = "#" * int(share * 20) + "." * (20 - int(share * 20))
        status = "ok" if result.summary.get("success") else f"FAIL ({result.summary.get('reason')})"
        name = Path(result.motion).stem if result.motion != "baked motion" else result.motion
        who = f"{self.labels[self.part]} " if self.labels[self.part] else ""
        print(
            f"[{bar}] {self.done}/{self.total} {who}{name} [{result.label}]: {status} | "
            f"{self.done / el * 60:.1f} runs/min | ETA {_mmss(eta)}",
            file=sys.stderr,
            flush=True,
        )
        if done == total:
            self.part += 1


def _mmss(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 60}m{s % 60:02d}s"


# --- the command ----------------------------------------------------------------------------------


def _check(args) -> int:
    from gmt_play.evaluation.check_metrics import analyse_clip
    from gmt_play.evaluation.check_report import assemble_policy, compare, write_check
    from gmt_play.evaluation.check_verdict import load_thresholds
    from gmt_play.evaluation.cli import expand_motions
    from gmt_play.evaluation.runner import EvalJob, EvalSetup, apply_setting, run_jobs
    from gmt_play.metrics import FailureRule
    from gmt_play.sim.options import SimOptions

    entries = args.policy_entries or []
    if args.policy_pending:
        raise ValueError(f"--{next(iter(args.policy_pending))} given without any --policy")
    if len(entries) > 2:
        raise ValueError(f"check compares at most two policies, got {len(entries)} --policy values")
    if args.workers < 1:
        raise ValueError(f"--workers must be at least 1, got {args.workers}")
    thresholds = load_thresholds(args.thresholds)
    sweeps = sweep_values(args.sweeps, args.sweep_points, args.sweep)
    out = Path(args.out)
    motions: list[str | None] = list(expand_motions(args.motions, out_dir=args.out)) or [None]
    labels = ["A", "B"][: len(entries)]
    plans = []
    for label, entry in zip(labels, entries):
        plan, vxml = plan_policy(label, entry, args, out)
        if plan.kind == "mjlab" and motions != [None]:
            raise ValueError(
                f"--policy {plan.policy}: an mjlab tracking policy carries its own motion and tracks only it; "
                "drop --motions (or check the two policies separately)"
            )
        plans.append((plan, vxml))
    base = SimOptions(duration=args.duration, seed=args.seed, failure=FailureRule(key_body_frame=args.failure_frame))
    seconds = [_clip_seconds(m, args.fps, args.duration) for m in motions]

    all_jobs, costs, metas = [], [], []
    for plan, vxml in plans:
        jobs, meta, cost = [], [], []
        for s in settings_for(plan, sweeps, vxml):
            options = base if s.sweep is None or s.value is None else apply_setting(base, s.sweep, s.value)
            for ci, m in enumerate(motions):
                jobs.append(EvalJob(len(jobs), m, options, label=s.name, physics_dt=s.physics_dt,
                                    robot_xml=s.robot_xml, analyse=analyse_clip if s.analyse else None))  # fmt: skip
                meta.append((ci, s))
                dt = s.physics_dt or plan.physics_dt
                cost.append(seconds[ci] / dt * (1.2 if s.analyse else 1.0))
        # Longest runs first: the last runs to finish are short, so the workers end together.
        order = sorted(range(len(jobs)), key=lambda i: -cost[i])
        all_jobs.append([jobs[i] for i in order])
        costs.append(cost)
        metas.append(meta)
    n_runs = sum(len(j) for j in all_jobs)
    print(
        f"gmt-play check: {len(plans)} polic{'y' if len(plans) == 1 else 'ies'} x {len(motions)} clips x "
        f"{len(all_jobs[0]) // max(len(motions), 1)} settings = {n_runs} runs on {args.workers} worker(s)",
        file=sys.stderr,
    )
    load_before = os.getloadavg()
    progress = Progress(costs, [p.label if len(plans) > 1 else "" for p, _ in plans])
    t0 = time.perf_counter()
    reports = []
    for (plan, _), jobs, meta in zip(plans, all_jobs, metas):
        setup = EvalSetup(plan.policy, plan.config, plan.spec, args.robot_xml, args.fps)
        results = run_jobs(setup, jobs, workers=args.workers, progress=progress)
        reports.append(assemble_policy(plan, results, meta, motions, sweeps, thresholds))
    wall = time.perf_counter() - t0
    config = {
        "motions": [m for m in motions if m is not None], "workers": args.workers, "duration": args.duration,
        "sweeps": sweeps, "seed": args.seed, "failure_frame": args.failure_frame, "robot_xml": args.robot_xml,
        "thresholds_file": args.thresholds, "runs": n_runs, "wall_s": wall,
        "load_average_before": list(load_before), "load_average_after": list(os.getloadavg()),
    }  # fmt: skip
    report = {"config": config, "thresholds": {k: vars(b) for k, b in thresholds.items()}, "policies": reports}
    if len(reports) == 2:
        report["comparison"] = compare(reports[0], reports[1])
    write_check(out, report)
    for r in reports:
        tag = f"{r['label']}: " if len(reports) > 1 else ""
        counts = {v: sum(1 for c in r["criteria"] if c["verdict"] == v) for v in ("pass", "warn", "fail")}
        print(f"{tag}{r['policy']}: {r['overall'].upper()} ({counts['pass']} pass, {counts['warn']} warn, "
              f"{counts['fail']} fail)")  # fmt: skip
        for c in r["criteria"]:
            if c["verdict"] != "pass":
                print(f"  {c['verdict']:<4} {c['title']}: {c['reason']}")
    print(f"{n_runs} runs in {wall:.1f} s (load average {load_before[0]:.1f} at the start); {out}/check.html")
    broken = [e for r in reports for e in r["errors"]]
    for e in broken:
        print(f"gmt-play check: {e['motion']} [{e['setting']}]: {e['error']}", file=sys.stderr)
    return 1 if broken or any(r["overall"] == "fail" for r in reports) else 0

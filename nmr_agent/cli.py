"""The ``nmr`` command line: one entry point, one subcommand per job."""

from __future__ import annotations

import json
import os
import re
from collections.abc import Collection, Iterator
from contextlib import contextmanager
from pathlib import Path

import typer

from expert.config import CollectConfig
from nmr_agent.cli_options import config_options
from nmr_agent.evaluation.config import BenchConfig, DriveConfig, ResultsConfig, TraceConfig
from nmr_agent.training.config import TrainConfig
from nmr_agent.training.dagger import DaggerConfig
from nmr_agent.training.paths import TRAIN_DATA, VAL_DATA
from nmr_env.records import write_json_atomic

app = typer.Typer(
    help="NMR: driving on the road-surface manifold.", no_args_is_help=True, add_completion=False
)
PRECISION_HELP = "encoder precision in training: auto (bf16 on CPUs with native bf16) | bf16 | fp32"
perf_app = typer.Typer(help="Throughput figures (--json FILE writes them).", no_args_is_help=True)
app.add_typer(perf_app, name="perf")


@contextmanager
def _single_core() -> Iterator[None]:
    """Pin this process to one core and one torch thread while measuring (figures are per core)."""
    import torch

    cores = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    threads = torch.get_num_threads()
    if cores:
        os.sched_setaffinity(0, {min(cores)})
    torch.set_num_threads(1)
    try:
        yield
    finally:
        if cores:
            os.sched_setaffinity(0, cores)
        torch.set_num_threads(threads)


def _write_json(path: Path | None, payload: dict) -> None:
    if path is not None:
        write_json_atomic(path, payload)


@perf_app.command("env")
def perf_env(
    json_path: Path = typer.Option(None, "--json", help="write the figures to this JSON file"),
    steps: int = typer.Option(300, min=1, help="steps timed with the full camera rig"),
    steps_no_cameras: int = typer.Option(2000, min=1, help="steps timed without cameras"),
    env_id: str = typer.Option("NMR-Graded-v0", help="environment id"),
) -> None:
    """Environment steps/s (with and without cameras) and reset time, on one core."""
    from nmr_agent.driving.registry import make_agent
    from nmr_env.perf import measure_env

    with _single_core():
        figures = measure_env(
            lambda dt: make_agent("expert", dt=dt),
            env_id,
            steps=steps,
            steps_no_cameras=steps_no_cameras,
        )
    for key in ("steps_per_s", "steps_per_s_no_cameras", "reset_s", "reset_s_same_town"):
        typer.echo(f"{key:24s} {figures[key]:10.3f}")
    _write_json(json_path, figures)


@perf_app.command("signals")
def perf_signals(
    json_path: Path = typer.Option(None, "--json", help="write the rows and bins to this JSON"),
    town_seeds: str = typer.Option(
        "901,903,906,915,922,926", help="comma-separated Graded town seeds the expert drives"
    ),
    max_steps: int = typer.Option(500, min=1, help="steps driven per town"),
    suite: str = typer.Option("graded", help="the towns' terrain: a suite's name"),
) -> None:
    """Pixels of the ego's own lit lamps per camera, 0-30 m before its stop line.

    The rig's criterion: the best camera's 10th percentile >= 4 px in every 5 m bin.
    """
    from dataclasses import asdict

    from expert.autopilot import Autopilot
    from nmr_env.camera import CameraRig
    from nmr_env.config import EnvConfig
    from nmr_env.suites import suite_terrain
    from nmr_env.visibility import MIN_LAMP_PIXELS, lamp_pixels_along_routes, summarise_visibility

    try:
        terrain = asdict(suite_terrain(suite))
    except ValueError as e:
        raise typer.BadParameter(str(e), param_hint="--suite") from None
    seeds = [int(v) for v in town_seeds.split(",") if v.strip()]
    rows = lamp_pixels_along_routes(Autopilot(), seeds, max_steps=max_steps, **terrain)
    bins = summarise_visibility(rows, CameraRig.of(EnvConfig()).names)
    for b in bins:
        lo, hi = b["bin_m"]
        cams = " ".join(f"{k} {v:.0f}" for k, v in b["median_per_camera"].items())
        typer.echo(
            f"{lo:4.0f}-{hi:<4.0f} m  frames {b['frames']:4d}  best p10 {b['best_p10']:5.1f}  "
            f"median {b['best_median']:5.1f}  | medians: {cams}"
        )
    ok = all(b["best_p10"] >= MIN_LAMP_PIXELS for b in bins)
    verdict = "met" if ok else "NOT met"
    typer.echo(f"criterion (p10 >= {MIN_LAMP_PIXELS} px in every bin): {verdict}")
    _write_json(json_path, {"rows": rows, "bins": bins, "town_seeds": seeds, "suite": suite})


def _agent_set_option():
    return typer.Option(
        [],
        "--agent-set",
        help="NAME=VALUE change to a learned agent's driving stack, any field of "
        "nmr_agent.driving.config.DrivingConfig (repeatable)",
    )


def _set_option(what: str):
    return typer.Option(
        [], "--set", help=f"FIELD=VALUE change to the {what} model config (repeatable)"
    )


def _model_overrides(items: list[str], presets: tuple[str, ...] = ("cpu",)) -> tuple[str, ...]:
    """``--set`` items, checked against each of ``presets`` (``BadParameter`` naming the field)."""
    from nmr_agent.model.config import preset

    try:
        for name in presets:
            preset(name).with_overrides(items)
    except ValueError as err:
        raise typer.BadParameter(str(err), param_hint="--set") from None
    return tuple(items)


def _names(text: str, valid: Collection[str], what: str, option: str) -> tuple[str, ...]:
    """Comma-separated names of ``option``, each one of ``valid`` (``BadParameter`` naming it)."""
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    for name in names:
        if name not in valid:
            raise typer.BadParameter(
                f"unknown {what} {name!r}; valid: {', '.join(valid)}", param_hint=option
            )
    return names


@perf_app.command("model")
def perf_model(
    json_path: Path = typer.Option(None, "--json", help="write the figures to this JSON file"),
    runs: int = typer.Option(50, min=1, help="timed steps per model (cpu preset)"),
    runs_paper: int = typer.Option(10, min=1, help="timed steps per model (paper preset)"),
    presets: str = typer.Option("cpu,paper", help="comma-separated presets to measure"),
    overrides: list[str] = _set_option("measured presets'"),
) -> None:
    """Latency of one closed-loop agent step (encode the cameras + the planner), one CPU thread."""
    from nmr_agent.model.config import PRESETS
    from nmr_agent.perf import measure_model

    names = _names(presets, PRESETS, "preset", "--presets")
    if not names:
        raise typer.BadParameter("names no preset", param_hint="--presets")
    changes = _model_overrides(overrides, names)
    with _single_core():
        figures = measure_model(runs, runs_paper, changes, names)
    for kind, by_preset in figures["models"].items():
        for name, f in by_preset.items():
            typer.echo(
                f"{kind:7s} {name:6s} median {f['latency_ms']:8.2f} ms  "
                f"p90 {f['latency_p90_ms']:8.2f} ms  params {f['params']:>10,d}"
            )
    _write_json(json_path, figures)


@perf_app.command("train")
def perf_train(
    json_path: Path = typer.Option(None, "--json", help="write the figures to this JSON file"),
    data: Path = typer.Option(Path(TRAIN_DATA), help="dataset to read batches from"),
    batch_size: int = typer.Option(16, min=1, help="frames per step"),
    steps: int = typer.Option(20, min=1, help="timed steps per model"),
    overrides: list[str] = _set_option("cpu preset's"),
    precision: str = typer.Option("auto", help=PRECISION_HELP),
) -> None:
    """Training samples/s of NMR and planar (cpu preset), loader throughput beside."""
    from nmr_agent.perf import measure_train
    from nmr_agent.training.precision import resolve

    try:
        resolve(precision)
    except ValueError as err:
        raise typer.BadParameter(str(err), param_hint="--precision") from None
    figures = measure_train(
        str(data), batch_size, steps, overrides=_model_overrides(overrides), precision=precision
    )
    for k, v in figures.items():
        if isinstance(v, float):
            typer.echo(f"{k:34s} {v:10.2f}")
    _write_json(json_path, figures)


@perf_app.command("collect")
def perf_collect(
    json_path: Path = typer.Option(None, "--json", help="write the figures to this JSON file"),
    episodes: int = typer.Option(8, min=1, help="episodes per measurement"),
    route_length: float = typer.Option(150.0, min=20.0, help="route length [m]"),
    work_dir: Path = typer.Option(Path("runs/perf_collect"), help="scratch directory (emptied)"),
    driver: str = typer.Option(
        "expert", help="also time on-policy collection with this learned driver (nmr, planar)"
    ),
) -> None:
    """Collector vs bare env steps/s, scaling to two workers, KB per frame, reader frames/s."""
    from expert.perf import measure_collect

    extra = {}
    if driver != "expert":
        from nmr_agent.driving.registry import learner_factory

        try:
            factory, sha = learner_factory(driver)
        except ValueError as err:
            raise typer.BadParameter(str(err), param_hint="--driver") from None
        extra = dict(driver=driver, learner_factory=factory, checkpoint_sha256=sha)
    figures = measure_collect(work_dir, episodes, route_length, **extra)
    keys = ["onpolicy_steps_per_s_2_workers"] if driver != "expert" else []
    for key in (
        *keys,
        "env_steps_per_s",
        "collect_steps_per_s_1_worker",
        "collect_steps_per_s_2_workers",
        "collect_vs_env_ratio",
        "scaling_2_workers",
        "kb_per_frame",
        "reader_frames_per_s",
    ):
        typer.echo(f"{key:30s} {figures[key]:10.3f}")
    _write_json(json_path, figures)


@app.command()
@config_options(TrainConfig, skip=("overrides", "data"))
def train(
    fields: dict,
    resume: bool = typer.Option(False, "--resume", help="continue the run where it stopped"),
    overrides: list[str] = _set_option("preset's"),
    data: list[str] = typer.Option(
        [TRAIN_DATA], "--data", help="training dataset; repeat it to train on an aggregate"
    ),
) -> None:
    """Behaviour cloning of NMR or the planar baseline (torchrun-ready); defaults: what ships."""
    from nmr_agent.model.checkpoint import CheckpointError
    from nmr_agent.training.train import train as run

    if fields["val"] in ("", "."):
        fields["val"] = None
    try:
        cfg = TrainConfig(**fields, data=tuple(data), overrides=tuple(overrides))
    except ValueError as err:
        raise typer.BadParameter(str(err)) from None
    try:
        metrics = run(cfg, resume=resume)
    except KeyboardInterrupt:
        typer.echo("interrupted: checkpoint kept; continue with the same command and --resume")
        raise typer.Exit(130) from None
    except (ValueError, CheckpointError) as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2) from None
    typer.echo(
        f"run {Path(cfg.out) / cfg.name}: "
        + ", ".join(f"{k} {v:.4g}" for k, v in metrics.items() if isinstance(v, (int, float)))
    )


@app.command("eval")
def eval_(
    ckpt: Path = typer.Option(..., help="checkpoint (model.pt or last.pt of a run)"),
    data: Path = typer.Option(Path(VAL_DATA), help="dataset to evaluate on"),
    frames: int = typer.Option(100, min=0, help="frames, spread over the dataset (0: all)"),
    json_path: Path = typer.Option(None, "--json", help="write the metrics to this JSON file"),
    heads_only: bool = typer.Option(
        False, "--heads-only", help="the decision heads alone (light, brake): one encoding a frame"
    ),
) -> None:
    """Offline metrics: IoU per class and time, ADE/FDE, surface errors, red-light P/R."""
    from expert.dataset import DatasetError
    from nmr_agent.evaluation.offline import evaluate
    from nmr_agent.model.checkpoint import CheckpointError

    try:
        metrics = evaluate(ckpt, data, frames, heads_only=heads_only)
    except (CheckpointError, DatasetError) as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2) from None
    for k, v in metrics.items():
        if "_t" in k and k.startswith(("iou_", "de_m")):
            continue
        typer.echo(f"{k:22s} {v:.4f}" if isinstance(v, float) else f"{k:22s} {v}")
    _write_json(json_path, metrics)


@app.command()
def calibrate(
    ckpt: Path = typer.Option(..., help="checkpoint to calibrate (model.pt of a run)"),
    out: Path = typer.Option(..., help="the calibrated checkpoint to write"),
    data: list[Path] = typer.Option(
        [Path(TRAIN_DATA)], help="the checkpoint's training dataset (repeat: its aggregate)"
    ),
    frames: int = typer.Option(200, min=0, help="frames, spread over the dataset (0: all)"),
    json_path: Path = typer.Option(None, "--json", help="write the fit to this JSON file"),
) -> None:
    """Fit per-class logit offsets on training frames (mIoU of the full grid); write a copy."""
    from expert.dataset import DatasetError
    from nmr_agent.model.checkpoint import CheckpointError
    from nmr_agent.training.calibration import calibrate as run

    if out.resolve() == ckpt.resolve():
        raise typer.BadParameter("--out must differ from --ckpt (the source is kept)")
    try:
        fit = run(ckpt, data, frames, out)
    except (CheckpointError, DatasetError, ValueError) as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2) from None
    names = list(fit["iou_after"])
    pairs = zip(names, fit["class_bias"], strict=True)
    typer.echo("class_bias " + " ".join(f"{c} {b:+.3f}" for c, b in pairs))
    for c in names:
        before, after = fit["iou_before"][c], fit["iou_after"][c]
        if before is not None:
            typer.echo(f"iou_{c:14s} {before:.4f} -> {after:.4f}")
    typer.echo(f"miou {fit['miou_before']:.4f} -> {fit['miou_after']:.4f} (training frames); {out}")
    _write_json(json_path, fit)


@app.command()
@config_options(ResultsConfig)
def results(fields: dict) -> None:
    """Expert, NMR and planar on the Graded, Flat, Steep, Crest, Hills and Hard suites: tables."""
    from nmr_agent.evaluation.results import report, run_results

    cfg = _config(ResultsConfig, fields)
    out = Path(cfg.out)
    try:
        payload = run_results(
            out, cfg.routes, cfg.seed, cfg.route_length, cfg.workers or None, cfg.agents,
            cfg.suites, cfg.ckpts(), cfg.max_steps, cfg.across_machines, cfg.backend,
        )  # fmt: skip
    except ValueError as err:
        raise typer.BadParameter(str(err), param_hint="--out") from None
    typer.echo(report(payload["runs"]))
    typer.echo(f"written: {out / 'results.json'}, {out / 'results.md'}, {out / 'results.png'}")


@app.command()
def figures(
    out: Path = typer.Option(Path("docs/figures"), help="directory for the PNG and JSON"),
    routes: int = typer.Option(3, min=1, help="test routes sampled for measurements"),
    suite: str = typer.Option("graded", help="a suite with terrain (graded, steep, crest, hills)"),
    ckpt: Path = typer.Option(None, help="NMR checkpoint for its error (default: shipped)"),
    no_model: bool = typer.Option(False, "--no-model", help="skip NMR's predicted surface"),
    every: int = typer.Option(10, min=1, help="measure every N-th step of a route"),
    steps: int = typer.Option(300, min=1, help="steps driven per route"),
    max_grade: float = typer.Option(None, help="override the suite's grade bound [m/m]"),
) -> None:
    """The coplanarity analysis: flat-ground localisation error against road inclination."""
    from nmr_agent.evaluation.figures import make_figures
    from nmr_agent.model.checkpoint import default_checkpoint
    from nmr_env.suites import SUITES

    graded = [name for name, terrain in SUITES.items() if not terrain.flat]
    if suite not in graded:
        raise typer.BadParameter(
            f"must be a suite with terrain ({', '.join(graded)}), got {suite!r}",
            param_hint="--suite",
        )
    path = None if no_model else (ckpt or default_checkpoint("nmr"))
    try:
        summary = make_figures(out, routes, path, suite, every, steps, max_grade)
    except ValueError as err:
        raise typer.BadParameter(str(err), param_hint="--max-grade") from None
    png = summary.pop("png")
    for k, v in summary.items():
        typer.echo(f"{k:28s} {v}")
    typer.echo(f"written: {png}")


@app.command()
def relief(
    suites: str = typer.Option("graded,crest,hills", help="comma-separated suites with terrain"),
    routes: int = typer.Option(20, min=1, help="routes per suite (the benchmark's first N)"),
    seed: int = typer.Option(0, help="the suites' seed (as nmr bench --seed)"),
    json_path: Path = typer.Option(None, "--json", help="write the figures to this JSON file"),
) -> None:
    """The suites' road profiles: inclination of the road ahead, block grades, crest sight."""
    from nmr_agent.evaluation.relief import suite_profile
    from nmr_env.suites import SUITES

    names = [n.strip() for n in suites.split(",") if n.strip()]
    for n in names:
        if n not in SUITES or SUITES[n].flat:
            graded = ", ".join(k for k, t in SUITES.items() if not t.flat)
            raise typer.BadParameter(f"{n!r} is not a suite with terrain ({graded})",
                                     param_hint="--suites")  # fmt: skip
    report: dict = {}
    typer.echo(
        f"{'suite':8s} {'routes':>6s} {'mean|dθ|°':>9s} {'p90|dθ|°':>8s} {'block g':>7s} "
        f"{'crests':>6s} {'sight m':>7s} {'S<stop@lim':>10s} {'S<stop@cru':>10s}"
    )
    tables = {}
    for n in names:
        prof = suite_profile(n, routes, seed)
        row = prof.summary()
        tables[n] = prof.crest_table()
        report[n] = {**row, "crest_table": tables[n]}
        typer.echo(
            f"{n:8s} {row['routes']:6d} {row['mean_rel_inclination_deg']:9.2f} "
            f"{row['p90_rel_inclination_deg']:8.2f} {row['median_block_grade']:7.3f} "
            f"{row['crests']:6d} {row['median_crest_sight_m']:7.1f} "
            f"{row['share_sight_below_stop_at_limit']:10.0%} "
            f"{row['share_sight_below_stop_at_cruise']:10.0%}"
        )
    for n, table in tables.items():
        typer.echo(f"\ncrests of {n} by grade break (medians; stop: at the speed limit "
                   f"13.9 m/s and at the cruise speed 9 m/s, on the descent beyond)")  # fmt: skip
        typer.echo(
            f"{'break':>9s} {'crests':>6s} {'curve m':>7s} {'descent':>7s} "
            f"{'sight m':>7s} {'stop@lim':>8s} {'stop@cru':>8s} {'S<lim':>6s} {'S<cru':>6s}"
        )
        for r in table:
            typer.echo(
                f"{r['break_lo']:4.2f}-{r['break_hi']:4.2f} {r['crests']:6d} {r['curve_m']:7.1f} "
                f"{r['descent']:7.3f} {r['sight_m']:7.1f} {r['stop_limit_m']:8.1f} "
                f"{r['stop_cruise_m']:8.1f} {r['share_below_limit']:6.0%} "
                f"{r['share_below_cruise']:6.0%}"
            )
    if json_path:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(report, indent=1))
        typer.echo(f"written: {json_path}")


@app.command()
@config_options(DriveConfig)
def drive(
    fields: dict,
    flat: bool = typer.Option(False, "--flat/--graded", help="flat town (as --suite flat)"),
    json_path: Path = typer.Option(
        None, "--json", help="write the route's score to this JSON file"
    ),
) -> None:
    """The main job: the shipped NMR agent drives one graded route; score and video."""
    from nmr_agent.evaluation.bench import RouteSpec, run_route
    from nmr_env.suites import SUITES, suite_world

    cfg = _config(DriveConfig, fields)
    if flat and cfg.suite not in ("graded", "flat"):
        raise typer.BadParameter(f"--flat and --suite {cfg.suite} disagree", param_hint="--flat")
    name = "flat" if flat else cfg.suite
    from dataclasses import asdict

    t, world = SUITES[name], asdict(suite_world(name))
    world["route_length"] = cfg.route_length or world["route_length"]
    spec = RouteSpec(0, cfg.town_seed, cfg.seed, max_grade=t.max_grade, flat=t.flat,
                     relief=t.relief, **world)  # fmt: skip
    r = run_route(spec, cfg.agent, cfg.ckpt or None, cfg.out, cfg.max_steps, progress=True,
                  still=cfg.still or None)  # fmt: skip
    typer.echo(
        f"route: town {cfg.town_seed} seed {cfg.seed} {name}, "
        f"{r['length']:.0f} m, ended: {r['end_reason'] or 'step limit'}"
    )
    typer.echo(
        f"driving score {r['driving_score']:.1f}  route completion "
        f"{r['route_completion']:.1f} %  infraction penalty {r['infraction_penalty']:.3f}"
    )
    for i in r["infraction_log"]:
        typer.echo(f"  {i['time']:6.1f} s  {i['kind']:22s} actor {i['actor_id']}")
    typer.echo(f"video: {cfg.out}")
    _write_json(json_path, {"agent": cfg.agent, **r})


def _config(cls, fields: dict):
    """``cls(**fields)``; its ``ValueError`` becomes a ``BadParameter`` naming the option.

    The option is the field the message starts with (the configs' messages do).
    """
    try:
        return cls(**fields)
    except ValueError as err:
        first = re.match(r"\w+", str(err))
        name = first.group(0) if first and first.group(0) in fields else None
        hint = f"--{name.replace('_', '-')}" if name else None
        raise typer.BadParameter(str(err), param_hint=hint) from None


def _agent_settings(agent: str, pairs: list[str]) -> dict[str, object]:
    """``--agent-set NAME=VALUE`` pairs as checked driving-stack changes (``BadParameter``)."""
    from nmr_agent.driving.config import DrivingConfig
    from nmr_agent.driving.registry import learned_kind

    if pairs and learned_kind(agent) is None:
        raise typer.BadParameter(
            f"applies to learned agents, not to {agent!r}", param_hint="--agent-set"
        )
    out: dict[str, str] = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if not sep:
            raise typer.BadParameter(f"expected NAME=VALUE, got {pair!r}", param_hint="--agent-set")
        out[name.strip()] = value.strip()
    try:
        return DrivingConfig().with_changes(out).changes()
    except ValueError as err:
        raise typer.BadParameter(str(err), param_hint="--agent-set") from None


@app.command()
@config_options(BenchConfig)
def bench(
    fields: dict,
    json_path: Path = typer.Option(None, "--json", help="write the results to this JSON file"),
    agent_set: list[str] = _agent_set_option(),
) -> None:
    """Closed-loop benchmark of an agent on a route suite, scored like the CARLA Leaderboard."""
    from nmr_agent.evaluation.bench import format_table, run_suite

    cfg = _config(BenchConfig, fields)
    s = cfg.suite_of()
    settings = _agent_settings(cfg.agent, agent_set)
    video = Path(cfg.video) if cfg.video else None
    result = run_suite(s, cfg.agent, cfg.ckpt or None, cfg.workers or None, video,
                       cfg.video_routes, settings=settings, backend=cfg.backend)  # fmt: skip
    typer.echo(format_table(result))
    _write_json(json_path, result)


@app.command()
def compare(
    a: Path = typer.Argument(..., help="an `nmr bench --json` file: the change"),
    b: Path = typer.Argument(..., help="an `nmr bench --json` file of the same suite: the base"),
    json_path: Path = typer.Option(None, "--json", help="write the comparison to this JSON file"),
) -> None:
    """Two bench runs of one suite paired by route: DS of A minus B (± s.e.), causes of each."""
    from nmr_agent.evaluation.compare import CompareError, compare_runs, load_run, report

    try:
        result = compare_runs(load_run(a), load_run(b))
    except CompareError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2) from None
    typer.echo(report(result))
    _write_json(json_path, result)


@app.command()
@config_options(TraceConfig)
def trace(
    fields: dict,
    agent_set: list[str] = _agent_set_option(),
    json_path: Path = typer.Option(None, "--json", help="write the rows and the score here"),
) -> None:
    """One bench route step by step: offset from the route, action, hazard, target, plan."""
    import dataclasses

    from nmr_agent.evaluation.bench import Suite
    from nmr_agent.evaluation.trace import HEADER, trace_route

    cfg = _config(TraceConfig, fields)
    settings = _agent_settings(cfg.agent, agent_set)
    spec = Suite(cfg.suite, cfg.routes, cfg.seed).specs()[cfg.route]
    ckpt = Path(cfg.ckpt) if cfg.ckpt else None
    rows, score = trace_route(spec, cfg.agent, ckpt, settings, cfg.every, cfg.start, cfg.stop,
                              cfg.max_steps)  # fmt: skip
    typer.echo(HEADER)
    for row in rows:
        typer.echo(row.line())
    typer.echo(
        f"route {cfg.route} of {cfg.suite}: RC {score['route_completion']:.1f}  "
        f"IP {score['infraction_penalty']:.3f}  DS {score['driving_score']:.1f}  "
        f"end {score['end_reason']} at {score['time']:.1f} s  infractions {score['infractions']}"
    )
    _write_json(json_path, {"score": score, "rows": [dataclasses.asdict(r) for r in rows]})


@app.command()
@config_options(CollectConfig, skip=("checkpoint_sha256",))
def collect(
    fields: dict,
    out: Path = typer.Option(..., help="dataset directory (a Minari dataset; its name is the id)"),
    workers: int = typer.Option(0, min=0, help="worker processes (0: all cores)"),
    backend: str = typer.Option("processes", help="processes | ray (a Ray cluster)"),
    ckpt: Path = typer.Option(
        None, help="the learned driver's checkpoint (--driver nmr|planar; default: shipped)"
    ),
    json_path: Path = typer.Option(None, "--json", help="write this run's summary here"),
) -> None:
    """Record episodes into a Minari dataset; rerun the same command to resume.

    The expert drives by default; with ``--driver nmr|planar`` the learned agent drives and
    the expert labels every state it reaches (on-policy rows for DAgger).
    """
    from expert.collect import collect as run
    from expert.verify import verify_dataset

    factory = None
    if fields["driver"] != "expert":
        from nmr_agent.driving.registry import learner_factory
        from nmr_agent.model.checkpoint import CheckpointError

        try:
            factory, fields["checkpoint_sha256"] = learner_factory(fields["driver"], ckpt)
        except CheckpointError as err:
            raise typer.BadParameter(str(err), param_hint="--ckpt") from None
        except ValueError as err:
            raise typer.BadParameter(str(err), param_hint="--driver") from None
    elif ckpt is not None:
        raise typer.BadParameter("applies to --driver nmr|planar only", param_hint="--ckpt")
    try:
        cfg = CollectConfig(**fields)
    except ValueError as err:
        raise typer.BadParameter(str(err)) from None
    try:
        summary = run(out, cfg, workers or None, backend=backend, learner_factory=factory)
    except KeyboardInterrupt:
        typer.echo("interrupted: finished episodes are kept; rerun the same command to resume")
        raise typer.Exit(130) from None
    except ValueError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2) from None
    report = verify_dataset(out)
    summary["verified_episodes"] = report.episodes
    summary["verify_ok"] = report.ok
    typer.echo(
        f"{summary['episodes_recorded']} episodes recorded ({summary['episodes_skipped']} "
        f"already there), {summary['frames_recorded']} frames, "
        f"{summary['frames_per_s']:.1f} frames/s, {summary['workers']} workers; "
        f"verified {report.episodes} episodes: {'ok' if report.ok else 'PROBLEMS'}"
    )
    _print_report(report)
    _write_json(json_path, summary)
    if not report.ok:
        raise typer.Exit(1)


@app.command()
@config_options(DaggerConfig)
def dagger(fields: dict) -> None:
    """DAgger rounds: on-policy collection, fine-tuning on the aggregate, a closed-loop check.

    Rerun the same command to resume; the curve DS-vs-round is in OUT/MODEL-curve.json.
    """
    from nmr_agent.model.checkpoint import CheckpointError
    from nmr_agent.training.dagger import dagger as run

    try:
        cfg = DaggerConfig(**fields)
        curve = run(cfg)
    except (ValueError, CheckpointError) as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2) from None
    for r in curve["rounds"]:
        ds = f"DS {r['driving_score']:.1f}" if "driving_score" in r else "not benched"
        typer.echo(f"round {r['round']}: {ds}  ({r['checkpoint']})")


def _print_report(report) -> None:
    for path, message in report.problems:
        typer.echo(f"BAD  {path}: {message}")
    for path, message in report.notes:
        typer.echo(f"note {path}: {message}")


@app.command()
def verify(
    root: Path = typer.Argument(..., help="dataset directory"),
    no_images: bool = typer.Option(False, "--no-images", help="skip decoding every image"),
) -> None:
    """Check a dataset; names every bad episode and file (exit status 1 if any)."""
    from expert.verify import verify_dataset

    report = verify_dataset(root, check_images=not no_images)
    _print_report(report)
    typer.echo(
        f"{report.episodes} episodes, {report.frames} frames ok; {len(report.problems)} problems"
    )
    if not report.ok:
        raise typer.Exit(1)


if __name__ == "__main__":
    app()

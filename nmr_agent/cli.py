"""The ``nmr`` command line: one entry point, one subcommand per job."""

from __future__ import annotations

import json
import os
from pathlib import Path

import typer

app = typer.Typer(
    help="NMR: driving on the road-surface manifold.", no_args_is_help=True, add_completion=False
)
perf_app = typer.Typer(help="Throughput figures (--json FILE writes them).", no_args_is_help=True)
app.add_typer(perf_app, name="perf")


def _single_core() -> None:
    """Pin this process to one core and one thread: the figures are per core."""
    try:
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    except (AttributeError, OSError):
        pass
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass


def _write_json(path: Path | None, payload: dict) -> None:
    if path is None:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(payload, indent=2))
    tmp.replace(path)


@perf_app.command("env")
def perf_env(
    json_path: Path = typer.Option(None, "--json", help="write the figures to this JSON file"),
    steps: int = typer.Option(300, min=1, help="steps timed with the four cameras"),
    steps_no_cameras: int = typer.Option(2000, min=1, help="steps timed without cameras"),
    env_id: str = typer.Option("NMR-Graded-v0", help="environment id"),
) -> None:
    """Environment steps/s (with and without cameras) and reset time, on one core."""
    from nmr_env.perf import measure_env

    _single_core()
    figures = measure_env(env_id, steps=steps, steps_no_cameras=steps_no_cameras)
    for key in ("steps_per_s", "steps_per_s_no_cameras", "reset_s", "reset_s_same_town"):
        typer.echo(f"{key:24s} {figures[key]:10.3f}")
    _write_json(json_path, figures)


@app.command()
def drive(
    seed: int = typer.Option(0, help="episode seed (route, traffic, lights)"),
    town_seed: int = typer.Option(7, help="town seed"),
    flat: bool = typer.Option(False, "--flat/--graded", help="flat or graded town"),
    agent: str = typer.Option("scripted", help="driver: 'scripted' (privileged route follower)"),
    out: Path = typer.Option(Path("runs/drive.mp4"), help="MP4 video of the drive"),
    max_steps: int = typer.Option(
        0, min=0, help="stop after this many steps (0: until the route ends)"
    ),
    json_path: Path = typer.Option(
        None, "--json", help="write the route's score to this JSON file"
    ),
) -> None:
    """Drive one graded route closed-loop, print its score, write a video."""
    import cv2
    import gymnasium as gym
    from tqdm import tqdm

    import nmr_env  # noqa: F401
    from expert.route_follower import RouteFollower

    if agent != "scripted":
        raise typer.BadParameter(
            f"unknown agent {agent!r}; available: 'scripted'", param_hint="--agent"
        )
    env = gym.make(
        "NMR-Flat-v0" if flat else "NMR-Graded-v0", render_mode="rgb_array", town_seed=town_seed
    )
    driver = RouteFollower(dt=env.unwrapped.config.policy_dt)
    out.parent.mkdir(parents=True, exist_ok=True)
    writer = None
    infractions = []
    try:
        env.reset(seed=seed)
        bar = tqdm(desc="drive", unit="step", mininterval=0.5)
        step = 0
        while True:
            _, _, terminated, truncated, info = env.step(driver.act(env.unwrapped.snapshot()))
            frame = env.render()
            if writer is None:
                writer = cv2.VideoWriter(
                    str(out),
                    cv2.VideoWriter_fourcc(*"mp4v"),
                    env.metadata["render_fps"],
                    (frame.shape[1], frame.shape[0]),
                )
            writer.write(frame[..., ::-1])
            infractions += info["infractions"]
            step += 1
            bar.update()
            bar.set_postfix(progress=f"{info['route_progress']:.0f}/{info['route_length']:.0f} m")
            if terminated or truncated or (max_steps and step >= max_steps):
                break
        bar.close()
    finally:
        if writer is not None:
            writer.release()
        env.close()
    score = info["score"]
    typer.echo(
        f"route: town {town_seed} seed {seed} {'flat' if flat else 'graded'}, "
        f"{info['route_length']:.0f} m, ended: {info['end_reason'] or 'step limit'}"
    )
    typer.echo(
        f"driving score {score['driving_score']:.1f}  route completion "
        f"{score['route_completion']:.1f} %  infraction penalty {score['infraction_penalty']:.3f}"
    )
    for i in infractions:
        typer.echo(f"  {i['time']:6.1f} s  {i['kind']:22s} actor {i['actor_id']}")
    typer.echo(f"video: {out}")
    _write_json(
        json_path,
        {
            "agent": agent,
            "town_seed": town_seed,
            "seed": seed,
            "flat": flat,
            "end_reason": info["end_reason"],
            **score,
            "infraction_log": infractions,
        },
    )


if __name__ == "__main__":
    app()

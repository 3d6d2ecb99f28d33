"""What `eval_metaworld.py` and `eval_libero.py` share (not run on its own): the connection to
`stpi-serve`, the closed loop with replanning, per-step timing, episode videos, the JSON summary
and the success-rate table.

A simulator plugs in as an object with two methods (see `Rollout`): `observe()` renders and
returns the observation dict sent to the server plus the frame recorded in the video, and
`act(row)` applies one row of the server's action chunk and steps the simulator.
The loop mirrors openpi's LIBERO example: ask the server for a chunk, execute its first
`--replan-steps` rows open loop, ask again, until success or `--max-steps`.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import os
import sys
import time
from pathlib import Path
from typing import Any, Protocol

import numpy as np

# Sent with every observation: stpi-serve reads it when its `--observation` mapping names it as
# the timestamp key (scripts/sim_observation.toml does); the `libero` preset ignores it.
TIMESTAMP_KEY = "observation/timestamp"


class EvalError(Exception):
    """A problem the user can fix (server, flags, assets); printed as one line, exit status 2."""


def select_headless_gl() -> str:
    """Pick MuJoCo's offscreen OpenGL before `mujoco` is imported: EGL unless the user chose.

    PyOpenGL must agree with MuJoCo about the platform, or the first render fails with an
    unhelpful ctypes error.
    """
    backend = os.environ.setdefault("MUJOCO_GL", "egl")
    if backend in ("egl", "osmesa"):
        os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    return backend


def add_common_args(
    parser: argparse.ArgumentParser, *, replan_steps: int, episodes: int, video_fps: int
) -> None:
    server = parser.add_argument_group("server (stpi-serve, openpi's websocket policy protocol)")
    server.add_argument("--host", default="127.0.0.1", help="server host or ws:// URI (default: %(default)s)")
    server.add_argument("--port", type=int, default=8000, help="server port (default: %(default)s)")
    server.add_argument(
        "--api-key", default=None, help="sent as `Authorization: Api-Key …` if the server wants one"
    )
    loop = parser.add_argument_group("closed loop")
    loop.add_argument(
        "--replan-steps",
        type=int,
        default=replan_steps,
        help="actions executed from each returned chunk before asking again (default: %(default)s); "
        "must not exceed the chunk length H the server returns",
    )
    loop.add_argument(
        "--episodes", type=int, default=episodes, help="episodes per task (default: %(default)s)"
    )
    loop.add_argument(
        "--seed", type=int, default=7, help="seed of the simulator's initial states (default: %(default)s)"
    )
    loop.add_argument(
        "--resize-size",
        type=int,
        default=224,
        help="images are resized with padding to this square side before sending, as openpi's "
        "examples do (default: %(default)s); the server resizes again to the model's side",
    )
    out = parser.add_argument_group("output")
    out.add_argument(
        "--out", type=Path, default=None, help="output folder (default: runs/eval/<simulator>-<UTC time>)"
    )
    out.add_argument("--no-video", action="store_true", help="write no MP4s (saves encoding time)")
    out.add_argument("--video-fps", type=int, default=video_fps, help="MP4 frame rate (default: %(default)s)")


def check_common_args(args: argparse.Namespace) -> None:
    for name in ("replan_steps", "episodes", "resize_size", "video_fps"):
        if getattr(args, name) < 1:
            raise EvalError(f"--{name.replace('_', '-')} must be at least 1, got {getattr(args, name)}")
    if not 0 < args.port < 65536:
        raise EvalError(f"--port must be in 1..65535, got {args.port}")


def default_out_dir(simulator: str) -> Path:
    # Under runs/, which git ignores, like the trainer's outputs.
    return Path("runs") / "eval" / f"{simulator}-{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}"


def connect(args: argparse.Namespace) -> Any:
    """An openpi `WebsocketClientPolicy`, or an `EvalError` saying why there is none."""
    import websockets.exceptions
    from openpi_client import websocket_client_policy

    where = args.host if args.host.startswith("ws") else f"ws://{args.host}:{args.port}"
    try:
        return websocket_client_policy.WebsocketClientPolicy(args.host, args.port, api_key=args.api_key)
    except websockets.exceptions.InvalidStatus as err:
        status = err.response.status_code
        hint = " (wrong or missing --api-key?)" if status in (401, 403) else ""
        raise EvalError(
            f"the server at {where} refused the websocket connection: HTTP {status}{hint}"
        ) from err
    except (OSError, websockets.exceptions.WebSocketException) as err:
        raise EvalError(
            f"no policy server reachable at {where} ({err}); start one first, e.g. "
            f"`stpi-serve --checkpoint runs/smoke/stage3 --port {args.port} --observation libero`"
        ) from err


def spec_action_parts(
    row: np.ndarray, position_scale: float, rotation_scale: float
) -> tuple[np.ndarray, np.ndarray, float]:
    """A SPEC §3.9 action row [Δx (3, m), Δθ (3, rad), g (opening in [0, 1]), Δt (s)] in a
    simulator's normalised delta units: Δx / position_scale and Δθ / rotation_scale clipped to
    [−1, 1], and the gripper as −1 = open … +1 = closed (Meta-World's and robosuite's sign).
    """
    if row.shape[0] < 7:
        raise EvalError(
            f"the server's action rows have {row.shape[0]} dims; expected SPEC §3.9's 8 "
            "(Δx 3, Δθ 3, gripper 1, Δt 1), at least the first 7"
        )
    xyz = np.clip(row[:3] / position_scale, -1.0, 1.0)
    rot = np.clip(row[3:6] / rotation_scale, -1.0, 1.0)
    grip = float(np.clip(1.0 - 2.0 * row[6], -1.0, 1.0))
    return xyz, rot, grip


@dataclasses.dataclass
class StepTimes:
    """Seconds spent per part of the loop, one entry per call."""

    policy: list[float] = dataclasses.field(default_factory=list)
    server: list[float] = dataclasses.field(default_factory=list)
    sim: list[float] = dataclasses.field(default_factory=list)
    render: list[float] = dataclasses.field(default_factory=list)

    def extend(self, other: StepTimes) -> None:
        for field in dataclasses.fields(self):
            getattr(self, field.name).extend(getattr(other, field.name))

    def summary_ms(self) -> dict[str, dict[str, float]]:
        return {
            field.name: _stats_ms(getattr(self, field.name))
            for field in dataclasses.fields(self)
            if getattr(self, field.name)
        }


def _stats_ms(values: list[float]) -> dict[str, float]:
    ms = np.asarray(values) * 1e3
    return {
        "count": int(ms.size),
        "mean": round(float(ms.mean()), 3),
        "p50": round(float(np.percentile(ms, 50)), 3),
        "p99": round(float(np.percentile(ms, 99)), 3),
    }


class Rollout(Protocol):
    # Simulated seconds per `act` call, for the frames' timestamps.
    control_period_s: float

    def observe(self) -> tuple[dict[str, Any], np.ndarray]: ...

    def act(self, action: np.ndarray) -> bool:
        """Apply one action row; True once the task counts as solved."""
        ...


@dataclasses.dataclass
class Episode:
    task: str
    index: int
    success: bool
    steps: int
    infers: int
    video: str | None
    captions: list[str]
    times: StepTimes


def _server_seconds(reply: dict[str, Any]) -> float | None:
    # openpi's own server reports `server_timing.infer_ms`; stpi-serve uses the same shape.
    timing = reply.get("server_timing")
    if isinstance(timing, dict) and "infer_ms" in timing:
        return float(timing["infer_ms"]) / 1e3
    return None


def _captions(reply: dict[str, Any]) -> list[str]:
    plan = reply.get("captions")
    if isinstance(plan, (list, tuple)):
        return [str(c) for c in plan]
    return []


def request_chunk(
    client: Any, obs: dict[str, Any], replan_steps: int, times: StepTimes
) -> tuple[np.ndarray, list[str]]:
    start = time.perf_counter()
    try:
        reply = client.infer(obs)
    except RuntimeError as err:
        # openpi-client turns the server's text frame (its error message) into a RuntimeError.
        raise EvalError(f"the server rejected the observation: {err}") from err
    times.policy.append(time.perf_counter() - start)
    server_s = _server_seconds(reply)
    if server_s is not None:
        times.server.append(server_s)
    actions = np.asarray(reply.get("actions"))
    if actions.ndim != 2 or actions.shape[0] == 0:
        raise EvalError(
            f"the server's reply has `actions` of shape {actions.shape}; expected [H, action dims]"
        )
    if actions.shape[0] < replan_steps:
        raise EvalError(
            f"the server returns chunks of {actions.shape[0]} actions, fewer than --replan-steps "
            f"{replan_steps} (use --replan-steps {actions.shape[0]} or less)"
        )
    if not np.all(np.isfinite(actions)):
        raise EvalError("the server returned non-finite actions")
    return actions[:replan_steps], _captions(reply)


def run_episode(
    rollout: Rollout,
    client: Any,
    *,
    task: str,
    index: int,
    args: argparse.Namespace,
    progress: Any,
) -> Episode:
    """One closed-loop episode from a freshly reset simulator."""
    times = StepTimes()
    plan: collections.deque[np.ndarray] = collections.deque()
    frames: list[np.ndarray] = []
    captions: list[str] = []
    success, steps, infers = False, 0, 0
    while steps < args.max_steps and not success:
        start = time.perf_counter()
        obs, frame = rollout.observe()
        times.render.append(time.perf_counter() - start)
        frames.append(frame)
        # Simulated time, not the server's clock at arrival: on a CPU renderer a step takes far
        # longer than the control period, and the model's window should see the robot's time.
        obs[TIMESTAMP_KEY] = np.float64(steps * rollout.control_period_s)
        if not plan:
            if infers == 0:
                # stpi-serve starts a new episode (frames, plan) at an observation carrying this:
                # consecutive episodes of one task share the prompt, so it would not on its own.
                obs["reset"] = True
            chunk, plan_captions = request_chunk(client, obs, args.replan_steps, times)
            plan.extend(chunk)
            infers += 1
            captions = plan_captions or captions
        start = time.perf_counter()
        success = rollout.act(plan.popleft())
        times.sim.append(time.perf_counter() - start)
        steps += 1
        progress.update(1)
    video = None
    if not args.no_video:
        video = write_video(
            args.out / "videos" / f"{task}_ep{index:03d}_{'success' if success else 'failure'}.mp4",
            frames,
            args.video_fps,
        )
    return Episode(task, index, success, steps, infers, video, captions, times)


def write_video(path: Path, frames: list[np.ndarray], fps: int) -> str:
    import imageio.v2 as imageio

    path.parent.mkdir(parents=True, exist_ok=True)
    # macro_block_size=1: the frames' side need not be a multiple of 16 (no silent rescale).
    imageio.mimwrite(path, frames, fps=fps, codec="libx264", macro_block_size=1, quality=6)
    return str(path)


def run_tasks(tasks: list[str], make_rollout: Any, client: Any, args: argparse.Namespace) -> list[Episode]:
    """Every episode of every task, with one progress bar over all of their steps.

    `make_rollout(task, index)` resets the simulator for episode `index`; the episode's first
    request resets the server's rolling state.
    """
    from tqdm import tqdm

    total = len(tasks) * args.episodes * args.max_steps
    episodes: list[Episode] = []
    with tqdm(total=total, unit="step", dynamic_ncols=True, file=sys.stderr) as progress:
        for task in tasks:
            for index in range(args.episodes):
                progress.set_description(f"{task} ep {index + 1}/{args.episodes}")
                rollout = make_rollout(task, index)
                episode = run_episode(rollout, client, task=task, index=index, args=args, progress=progress)
                # An early success leaves steps unspent; keep the bar's total (and ETA) honest.
                progress.total -= args.max_steps - episode.steps
                progress.refresh()
                episodes.append(episode)
                solved = sum(e.success for e in episodes)
                progress.set_postfix(success=f"{solved}/{len(episodes)}")
                tqdm.write(
                    f"{task} episode {index + 1}: {'success' if episode.success else 'failure'} after "
                    f"{episode.steps} steps, {episode.infers} requests",
                    file=sys.stderr,
                )
    return episodes


def summarize(
    episodes: list[Episode],
    *,
    simulator: str,
    args: argparse.Namespace,
    metadata: dict[str, Any],
    extra: dict[str, Any],
) -> dict[str, Any]:
    per_task: dict[str, list[Episode]] = collections.defaultdict(list)
    for episode in episodes:
        per_task[episode.task].append(episode)
    all_times = StepTimes()
    for episode in episodes:
        all_times.extend(episode.times)
    return {
        "simulator": simulator,
        "command": " ".join(sys.argv),
        "settings": {
            k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items() if k != "api_key"
        },
        "server_metadata": _jsonable(metadata),
        **extra,
        "success_rate": _rate(episodes),
        "tasks": {
            task: {
                "episodes": len(eps),
                "successes": sum(e.success for e in eps),
                "success_rate": _rate(eps),
                "runs": [_episode_json(e) for e in eps],
            }
            for task, eps in per_task.items()
        },
        "timing_ms": all_times.summary_ms(),
    }


def _rate(episodes: list[Episode]) -> float:
    return sum(e.success for e in episodes) / len(episodes) if episodes else 0.0


def _episode_json(episode: Episode) -> dict[str, Any]:
    return {
        "episode": episode.index,
        "success": episode.success,
        "steps": episode.steps,
        "requests": episode.infers,
        "video": episode.video,
        "last_captions": episode.captions,
        "timing_ms": episode.times.summary_ms(),
    }


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    return value


def write_summary(summary: dict[str, Any], out: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    path = out / "summary.json"
    path.write_text(json.dumps(summary, indent=2) + "\n")
    return path


def format_table(summary: dict[str, Any]) -> str:
    rows = [(task, t["episodes"], t["successes"], t["success_rate"]) for task, t in summary["tasks"].items()]
    total_eps = sum(r[1] for r in rows)
    rows.append(("all", total_eps, sum(r[2] for r in rows), summary["success_rate"]))
    width = max(len("task"), *(len(r[0]) for r in rows))
    lines = [
        f"{'task':<{width}}  episodes  successes  success rate",
        f"{'-' * width}  --------  ---------  ------------",
    ]
    lines += [f"{task:<{width}}  {eps:>8}  {ok:>9}  {rate * 100:>11.1f}%" for task, eps, ok, rate in rows]
    timing = summary["timing_ms"]
    for part, label in (
        ("policy", "policy round trip / request"),
        ("server", "server inference / request"),
        ("render", "render + observation / step"),
        ("sim", "action mapping + sim step / step"),
    ):
        if part in timing:
            t = timing[part]
            lines.append(
                f"{label}: mean {t['mean']:.1f} ms, p50 {t['p50']:.1f} ms, p99 {t['p99']:.1f} ms ({t['count']})"
            )
    return "\n".join(lines)


def main_guard(run: Any) -> None:
    """Run `run()`, turning an `EvalError` into one line on stderr and exit status 2."""
    try:
        run()
    except EvalError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        sys.exit(130)

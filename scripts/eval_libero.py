#!/usr/bin/env python3
"""Closed-loop LIBERO evaluation of a policy served by `stpi-serve` (issue 20.4).

Runs a LIBERO task suite the way openpi's LIBERO example (examples/libero/main.py) does: each
task's fixed initial states, 10 idle steps while the objects settle, 256×256 renders of the
agent-view and wrist cameras rotated by 180° and resized with padding to --resize-size, a chunk
requested every --replan-steps actions over openpi's websocket protocol with the unchanged
`openpi-client`, and success when LIBERO's goal predicates hold (`done`). Writes one MP4 per
episode, `summary.json`, and prints a success-rate table.

Set-up (a venv outside the repo; Python 3.11; versions pinned in scripts/requirements-libero.txt):

    python3.11 -m venv /work/venvs/libero
    /work/venvs/libero/bin/pip install -r scripts/requirements-libero.txt
    apt-get install libegl1 libgl1-mesa-dri     # headless EGL (or libosmesa6 with MUJOCO_GL=osmesa)

The `libero` 0.1.1 package on PyPI has the BDDL task files and initial states but not the scene
assets (the whole `libero/libero/assets/` folder: scene XMLs, object meshes and textures, about
206 MB); without them it would try to download them from a model hub when the first scene is
built. Take them from LIBERO's GitHub repository and pass the folder with --assets:

    git clone --depth 1 https://github.com/Lifelong-Robot-Learning/LIBERO /opt/LIBERO
    ... eval_libero.py --assets /opt/LIBERO/libero/libero/assets

(or link that folder to `libero/libero/assets` inside the installed package, where the package
looks first; then --assets is not needed).

Run (the server first, in another terminal):

    stpi-serve --checkpoint <run>/stage3 --port 8000 --observation libero
    /work/venvs/libero/bin/python scripts/eval_libero.py --suite libero_spatial --episodes 50 \\
        --assets /opt/LIBERO/libero/libero/assets

What the server receives (openpi's LIBERO keys, the `libero` preset of stpi-serve):
  observation/image        agent-view camera, uint8 [S, S, 3], S = --resize-size
  observation/wrist_image  eye-in-hand camera, same format
  observation/state        float32 [8]: end-effector position (m), its orientation as a rotation
                           vector (rad), the two finger joint positions (m)
  prompt                   the task's language instruction from its BDDL file

How an action row of the policy (SPEC §3.9: Δx (3, m), Δθ (3, rad), g (1, opening in [0, 1]),
Δt (1, s)) becomes LIBERO's 7-D action for robosuite's OSC_POSE controller, whose inputs in
[−1, 1] are scaled to at most 0.05 m and 0.5 rad per step (robosuite 1.4's osc_pose.json):
Δpos = clip(Δx / --position-scale), Δrot = clip(Δθ / --rotation-scale), grip = 1 − 2 g
(−1 opens, +1 closes); Δt is dropped (LIBERO steps at a fixed 20 Hz).

Exit status: 0 after a complete run (whatever the success rate), 2 on a usage, asset or server
problem (message on stderr), 130 on Ctrl-C.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import sim_eval  # noqa: E402

# Steps per episode after the idle steps, from openpi's example: a little above each suite's
# longest training demonstration.
SUITE_MAX_STEPS = {
    "libero_spatial": 220,
    "libero_object": 280,
    "libero_goal": 300,
    "libero_10": 520,
    "libero_90": 400,
}
ENV_RESOLUTION = 256
IDLE_ACTION = [0.0] * 6 + [-1.0]
ASSET_FOLDERS = (
    "articulated_objects",
    "scenes",
    "stable_hope_objects",
    "stable_scanned_objects",
    "textures",
    "turbosquid_objects",
)
ASSET_HELP = (
    "the libero package from PyPI ships no scene assets; get them with "
    "`git clone --depth 1 https://github.com/Lifelong-Robot-Learning/LIBERO /opt/LIBERO` and pass "
    "--assets /opt/LIBERO/libero/libero/assets (see --help)"
)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        epilog=__doc__.split("\n\n", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sim = parser.add_argument_group("LIBERO")
    sim.add_argument(
        "--suite",
        default="libero_spatial",
        help=f"task suite: {', '.join(SUITE_MAX_STEPS)} (default: %(default)s)",
    )
    sim.add_argument(
        "--tasks", default=None, help="comma-separated task indices within the suite (default: all)"
    )
    sim.add_argument(
        "--assets",
        type=Path,
        default=None,
        help="LIBERO's assets folder (default: the one inside the installed package)",
    )
    sim.add_argument(
        "--idle-steps",
        type=int,
        default=10,
        help="steps with the gripper open and no motion before the policy starts (default: %(default)s)",
    )
    sim.add_argument(
        "--max-steps",
        type=int,
        default=None,
        help="policy steps per episode (default: the suite's value from openpi's example)",
    )
    sim.add_argument(
        "--position-scale",
        type=float,
        default=0.05,
        help="metres per unit of OSC_POSE's position input (default: %(default)s)",
    )
    sim.add_argument(
        "--rotation-scale",
        type=float,
        default=0.5,
        help="radians per unit of OSC_POSE's rotation input (default: %(default)s)",
    )
    sim_eval.add_common_args(parser, replan_steps=5, episodes=50, video_fps=10)
    return parser.parse_args(argv)


def check_args(args: argparse.Namespace) -> None:
    sim_eval.check_common_args(args)
    if args.suite not in SUITE_MAX_STEPS:
        raise sim_eval.EvalError(
            f"unknown LIBERO suite {args.suite!r} in --suite; expected one of {', '.join(SUITE_MAX_STEPS)}"
        )
    args.max_steps = args.max_steps or SUITE_MAX_STEPS[args.suite]
    if args.max_steps < 1 or args.idle_steps < 0:
        raise sim_eval.EvalError("--max-steps must be at least 1 and --idle-steps at least 0")
    if not (args.position_scale > 0 and args.rotation_scale > 0):
        raise sim_eval.EvalError("--position-scale and --rotation-scale must be positive")


def libero_package() -> Path:
    """The installed `libero/libero` folder, found without importing it (importing asks questions)."""
    spec = importlib.util.find_spec("libero")
    if spec is None or not spec.submodule_search_locations:
        raise sim_eval.EvalError(
            "the `libero` package is not installed in this Python; see --help for the set-up"
        )
    return Path(next(iter(spec.submodule_search_locations))) / "libero"


def ensure_config(package: Path) -> None:
    """Write LIBERO's path config if there is none: on first import the package would otherwise
    stop and ask on stdin where to keep datasets."""
    folder = Path(os.environ.get("LIBERO_CONFIG_PATH", "~/.libero")).expanduser()
    config = folder / "config.yaml"
    if config.exists():
        return
    folder.mkdir(parents=True, exist_ok=True)
    paths = {
        "benchmark_root": package,
        "bddl_files": package / "bddl_files",
        "init_states": package / "init_files",
        "datasets": package.parent / "datasets",
        "assets": package / "assets",
    }
    config.write_text("".join(f"{key}: {value}\n" for key, value in paths.items()))
    print(f"wrote LIBERO's path config {config} (the package's own defaults)", file=sys.stderr)


def check_assets(args: argparse.Namespace, package: Path) -> Path:
    assets = (args.assets or package / "assets").expanduser().resolve()
    if not assets.is_dir():
        raise sim_eval.EvalError(f"LIBERO assets folder {assets} does not exist: {ASSET_HELP}")
    missing = [name for name in ASSET_FOLDERS if not (assets / name).is_dir()]
    if missing:
        raise sim_eval.EvalError(f"LIBERO assets folder {assets} lacks {', '.join(missing)}: {ASSET_HELP}")
    return assets


def open_suite(args: argparse.Namespace) -> tuple[Any, list[int]]:
    package = libero_package()
    assets = check_assets(args, package)
    ensure_config(package)
    import libero.libero
    from libero.libero import benchmark

    # get_assets_path() returns this cached folder when it exists, so the package never goes
    # looking for a download.
    libero.libero._assets_path_cache = str(assets)
    suite = benchmark.get_benchmark_dict()[args.suite]()
    if args.tasks is None:
        return suite, list(range(suite.n_tasks))
    try:
        ids = [int(t) for t in args.tasks.split(",") if t.strip()]
    except ValueError as err:
        raise sim_eval.EvalError(f"--tasks must be comma-separated task indices, got {args.tasks!r}") from err
    bad = [i for i in ids if not 0 <= i < suite.n_tasks]
    if bad or not ids:
        raise sim_eval.EvalError(f"--tasks {args.tasks!r}: {args.suite} has tasks 0..{suite.n_tasks - 1}")
    return suite, ids


def rotation_vector(quat_xyzw: np.ndarray) -> np.ndarray:
    """Axis × angle of a unit quaternion in robosuite's (x, y, z, w) order."""
    w = float(np.clip(quat_xyzw[3], -1.0, 1.0))
    sin_half = math.sqrt(max(0.0, 1.0 - w * w))
    if sin_half < 1e-9:
        return np.zeros(3)
    return np.asarray(quat_xyzw[:3], dtype=np.float64) / sin_half * (2.0 * math.acos(w))


class LiberoTask:
    """One task's environment and initial states, reused by its episodes."""

    def __init__(self, suite: Any, task_id: int, args: argparse.Namespace) -> None:
        from libero.libero import get_libero_path
        from libero.libero.envs import OffScreenRenderEnv

        task = suite.get_task(task_id)
        self.instruction = str(task.language)
        self.init_states = suite.get_task_init_states(task_id)
        bddl = Path(get_libero_path("bddl_files")) / task.problem_folder / task.bddl_file
        self.env = OffScreenRenderEnv(
            bddl_file_name=str(bddl), camera_heights=ENV_RESOLUTION, camera_widths=ENV_RESOLUTION
        )
        # openpi's example seeds the env too: the seed moves objects even from a fixed initial state.
        self.env.seed(args.seed)
        self.args = args

    def episode(self, index: int) -> LiberoRollout:
        self.env.reset()
        obs = self.env.set_init_state(self.init_states[index % len(self.init_states)])
        for _ in range(self.args.idle_steps):
            obs, _, _, _ = self.env.step(IDLE_ACTION)
        return LiberoRollout(self, obs)

    def close(self) -> None:
        self.env.close()


class LiberoRollout:
    def __init__(self, task: LiberoTask, obs: dict[str, np.ndarray]) -> None:
        self.task, self.obs = task, obs
        # OffScreenRenderEnv wraps robosuite's environment, which steps at control_freq (20 Hz).
        self.control_period_s = 1.0 / float(task.env.env.control_freq)

    def observe(self) -> tuple[dict[str, Any], np.ndarray]:
        from openpi_client import image_tools

        size = self.task.args.resize_size
        # LIBERO renders upside down relative to its training data; openpi rotates by 180°.
        image, wrist = (
            image_tools.resize_with_pad(np.ascontiguousarray(self.obs[key][::-1, ::-1]), size, size)
            for key in ("agentview_image", "robot0_eye_in_hand_image")
        )
        state = np.concatenate(
            [
                self.obs["robot0_eef_pos"],
                rotation_vector(self.obs["robot0_eef_quat"]),
                self.obs["robot0_gripper_qpos"],
            ]
        )
        obs = {
            "observation/image": image,
            "observation/wrist_image": wrist,
            "observation/state": state.astype(np.float32),
            "prompt": self.task.instruction,
        }
        return obs, np.concatenate([image, wrist], axis=1)

    def act(self, action: np.ndarray) -> bool:
        args = self.task.args
        xyz, rot, grip = sim_eval.spec_action_parts(
            np.asarray(action, dtype=np.float64), args.position_scale, args.rotation_scale
        )
        self.obs, _, done, _ = self.task.env.step([*xyz, *rot, grip])
        return bool(done)


def run(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    gl = sim_eval.select_headless_gl()
    check_args(args)
    suite, task_ids = open_suite(args)
    args.out = args.out or sim_eval.default_out_dir(args.suite)
    client = sim_eval.connect(args)
    names = {f"{args.suite}-{i:02d}": i for i in task_ids}
    envs: dict[str, LiberoTask] = {}

    def make_rollout(name: str, index: int) -> LiberoRollout:
        if name not in envs:
            # One live scene at a time: LIBERO scenes are large.
            for env in envs.values():
                env.close()
            envs.clear()
            envs[name] = LiberoTask(suite, names[name], args)
        return envs[name].episode(index)

    try:
        episodes = sim_eval.run_tasks(list(names), make_rollout, client, args)
    finally:
        for env in envs.values():
            env.close()
    instructions = {name: str(suite.get_task(i).language) for name, i in names.items()}
    summary = sim_eval.summarize(
        episodes,
        simulator="libero",
        args=args,
        metadata=client.get_server_metadata(),
        extra={"mujoco_gl": gl, "instructions": instructions},
    )
    path = sim_eval.write_summary(summary, args.out)
    print(sim_eval.format_table(summary))
    print(f"summary: {path}" + ("" if args.no_video else f"; videos: {args.out / 'videos'}"))


if __name__ == "__main__":
    sim_eval.main_guard(run)

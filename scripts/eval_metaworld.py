#!/usr/bin/env python3
"""Closed-loop Meta-World evaluation of a policy served by `stpi-serve` (issue 20.4).

Runs Meta-World v3 tasks (the `metaworld` package ships its MuJoCo scenes) in MuJoCo, renders the
cameras offscreen, sends each observation to the server over openpi's websocket policy protocol
with the unchanged `openpi-client`, executes the first --replan-steps actions of every returned
chunk, and counts an episode as solved when Meta-World's own `info["success"]` turns true. Writes
one MP4 per episode, `summary.json`, and prints a success-rate table.

Set-up (a venv outside the repo; versions pinned in scripts/requirements-sim.txt):

    python3.11 -m venv /work/venvs/sim
    /work/venvs/sim/bin/pip install -r scripts/requirements-sim.txt
    apt-get install libegl1 libgl1-mesa-dri     # headless EGL (or libosmesa6 with MUJOCO_GL=osmesa)

Run (the server first, in another terminal):

    stpi-serve --checkpoint <run>/stage3 --port 8000 --observation scripts/sim_observation.toml
    /work/venvs/sim/bin/python scripts/eval_metaworld.py --tasks push-v3 --episodes 3

(`--observation libero` works too; scripts/sim_observation.toml adds the frames' simulated
time. The smoke checkpoint returns chunks of 4 actions: add `--replan-steps 4`, and
`--fast-render` for a quick CPU run.)

What the server receives (the keys of its `libero` observation preset):
  observation/image        camera 1 of --cameras (default corner2, placed and rotated as
                           LeRobot's Meta-World env does), uint8 [S, S, 3], S = --resize-size
  observation/wrist_image  camera 2 of --cameras (default gripperPOV), same format
  observation/state        float32 [4]: hand position (m, world frame) and the gripper opening
                           in [0, 1] (Meta-World's first four observation entries; LeRobot's
                           `agent_pos`)
  prompt                   the task's instruction (TASK_INSTRUCTIONS below)

How an action row of the policy (SPEC §3.9: Δx (3, m), Δθ (3, rad), g (1, opening in [0, 1]),
Δt (1, s)) becomes Meta-World's 4-D action [Δxyz, grip] in [−1, 1]:
  Δxyz = clip(Δx / --position-scale, −1, 1): Meta-World moves the hand's mocap target by
         action × 1 cm per step (`action_scale = 1/100`), so the default scale 0.01 m gives the
         displacement the policy asked for, up to Meta-World's 1 cm per-step limit;
  grip = clip(1 − 2 g, −1, 1): Meta-World closes the fingers at +1 and opens them at −1, while
         g = 1 means open;
  Δθ is dropped (Meta-World's Sawyer keeps the gripper's orientation fixed) and Δt is dropped
  (Meta-World steps at a fixed 12.5 ms: 5 physics steps of 2.5 ms).
Meta-World's world frame is used as the robot base frame; both have z up and the Sawyer's base
near the origin, so no rotation is applied.

Exit status: 0 after a complete run (whatever the success rate), 2 on a usage or server
problem (message on stderr), 130 on Ctrl-C.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import sim_eval  # noqa: E402

# Our own one-line instructions for the 50 v3 tasks, written from what each task's success
# check measures. A policy fine-tuned on other wording should be given its own table.
TASK_INSTRUCTIONS: dict[str, str] = {
    "assembly-v3": "pick up the ring nut and put it down over the peg",
    "basketball-v3": "pick up the ball and drop it into the basketball hoop",
    "bin-picking-v3": "move the puck from the left bin into the right bin",
    "box-close-v3": "pick up the lid and put it on the box",
    "button-press-topdown-v3": "press the button down from above",
    "button-press-topdown-wall-v3": "press the button behind the wall down from above",
    "button-press-v3": "push the button on the front of the box",
    "button-press-wall-v3": "push the button on the box behind the wall",
    "coffee-button-v3": "press the button on the coffee machine",
    "coffee-pull-v3": "pull the mug away from the coffee machine",
    "coffee-push-v3": "push the mug under the coffee machine",
    "dial-turn-v3": "turn the dial a quarter turn",
    "disassemble-v3": "lift the ring nut off the peg",
    "door-close-v3": "push the door closed",
    "door-lock-v3": "turn the door's lock knob down to lock it",
    "door-open-v3": "pull the door open by its handle",
    "door-unlock-v3": "turn the door's lock knob up to unlock it",
    "hand-insert-v3": "slide the block into the hole in the table",
    "drawer-close-v3": "push the drawer closed",
    "drawer-open-v3": "pull the drawer open by its handle",
    "faucet-open-v3": "turn the faucet handle to the left",
    "faucet-close-v3": "turn the faucet handle to the right",
    "hammer-v3": "pick up the hammer and hit the nail into the wall",
    "handle-press-side-v3": "press the handle down from the side",
    "handle-press-v3": "press the handle down",
    "handle-pull-side-v3": "pull the handle up from the side",
    "handle-pull-v3": "pull the handle up",
    "lever-pull-v3": "pull the lever up",
    "pick-place-wall-v3": "pick up the puck, carry it over the wall and put it on the goal",
    "pick-out-of-hole-v3": "lift the peg out of the hole",
    "pick-place-v3": "pick up the puck and put it on the goal",
    "plate-slide-v3": "slide the plate forward into the goal",
    "plate-slide-side-v3": "slide the plate sideways into the goal",
    "plate-slide-back-v3": "slide the plate back out of the goal towards the robot",
    "plate-slide-back-side-v3": "slide the plate sideways out of the goal",
    "peg-insert-side-v3": "pick up the peg and insert it into the hole from the side",
    "peg-unplug-side-v3": "pull the peg out of the hole sideways",
    "soccer-v3": "push the ball into the goal",
    "stick-push-v3": "pick up the stick and push the bottle with it",
    "stick-pull-v3": "pick up the stick and pull the bottle with it",
    "push-v3": "push the puck to the goal",
    "push-wall-v3": "push the puck around the wall to the goal",
    "push-back-v3": "push the puck back towards the robot to the goal",
    "reach-v3": "move the gripper to the goal",
    "reach-wall-v3": "move the gripper over the wall to the goal",
    "shelf-place-v3": "pick up the puck and put it on the shelf",
    "sweep-into-v3": "sweep the puck into the hole",
    "sweep-v3": "sweep the puck off the edge of the table",
    "window-open-v3": "slide the window open",
    "window-close-v3": "slide the window closed",
}

# LeRobot's Meta-World env moves corner2 here (the view of Seo et al. 2022's Meta-World
# renders) and its images are rotated by 180° relative to MuJoCo's raw render; doing the same
# gives a policy trained on LeRobot's Meta-World data the view it was trained on.
CORNER2_POSITION = (0.75, 0.075, 0.7)
ROTATED_CAMERAS = {"corner2"}
CAMERAS = ("topview", "corner", "corner2", "corner3", "corner4", "behindGripper", "gripperPOV")
VIEW_KEYS = ("observation/image", "observation/wrist_image")
# LeRobot's Meta-World evaluation length (Meta-World itself truncates at 500).
DEFAULT_MAX_STEPS = 400


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        epilog=__doc__.split("\n\n", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sim = parser.add_argument_group("Meta-World")
    sim.add_argument(
        "--tasks",
        default="push-v3",
        help="comma-separated v3 task names, `mt10` or `mt50` (default: %(default)s; see --list-tasks)",
    )
    sim.add_argument(
        "--list-tasks", action="store_true", help="print every task with its instruction and exit"
    )
    sim.add_argument(
        "--max-steps",
        type=int,
        default=DEFAULT_MAX_STEPS,
        help="steps per episode, at most 500 (default: %(default)s)",
    )
    sim.add_argument(
        "--cameras",
        default="corner2,gripperPOV",
        help="one or two Meta-World cameras sent as observation/image and observation/wrist_image "
        f"(default: %(default)s; choices: {', '.join(CAMERAS)})",
    )
    sim.add_argument(
        "--render-size",
        type=int,
        default=480,
        help="square render side before resizing, LeRobot's (default: %(default)s)",
    )
    sim.add_argument(
        "--fast-render",
        action="store_true",
        help="no shadows, reflections or multisampling: about 10x cheaper on a CPU renderer, but "
        "not the pixels LeRobot's Meta-World data was rendered with (for smoke runs)",
    )
    sim.add_argument(
        "--position-scale",
        type=float,
        default=0.01,
        help="metres per unit of Meta-World's Δxyz action (default: %(default)s)",
    )
    sim_eval.add_common_args(parser, replan_steps=5, episodes=3, video_fps=20)
    return parser.parse_args(argv)


def resolve_tasks(spec: str) -> list[str]:
    if spec.strip().lower() == "mt50":
        return list(TASK_INSTRUCTIONS)
    if spec.strip().lower() == "mt10":
        from metaworld import env_dict

        return list(env_dict.MT10_V3)
    tasks = [t.strip() for t in spec.split(",") if t.strip()]
    unknown = [t for t in tasks if t not in TASK_INSTRUCTIONS]
    if unknown or not tasks:
        raise sim_eval.EvalError(
            f"unknown Meta-World task(s) {', '.join(unknown) or '(none given)'} in --tasks; expected v3 "
            "names such as push-v3 (run with --list-tasks), mt10 or mt50"
        )
    return tasks


def check_args(args: argparse.Namespace) -> list[str]:
    sim_eval.check_common_args(args)
    if not 1 <= args.max_steps <= 500:
        raise sim_eval.EvalError(
            f"--max-steps must be in 1..500 (Meta-World truncates at 500), got {args.max_steps}"
        )
    if args.render_size < 16:
        raise sim_eval.EvalError(f"--render-size must be at least 16, got {args.render_size}")
    if not args.position_scale > 0:
        raise sim_eval.EvalError(f"--position-scale must be positive, got {args.position_scale}")
    cameras = [c.strip() for c in args.cameras.split(",") if c.strip()]
    bad = [c for c in cameras if c not in CAMERAS]
    if bad or not 1 <= len(cameras) <= len(VIEW_KEYS):
        raise sim_eval.EvalError(
            f"--cameras must name one or two of {', '.join(CAMERAS)}, got {args.cameras!r}"
        )
    args.cameras = cameras
    return resolve_tasks(args.tasks)


def to_metaworld_action(row: np.ndarray, position_scale: float) -> np.ndarray:
    """One SPEC §3.9 action row → Meta-World's [Δxyz, grip] (the module docstring says why)."""
    # Δθ is unused, so its scale does not matter.
    xyz, _, grip = sim_eval.spec_action_parts(row, position_scale, rotation_scale=1.0)
    return np.concatenate([xyz, [grip]]).astype(np.float32)


class MetaWorldTask:
    """One task's environment and renderer, reused by its episodes."""

    def __init__(self, task: str, args: argparse.Namespace) -> None:
        import metaworld
        import mujoco

        self.benchmark = metaworld.MT1(task, seed=args.seed)
        self.env = self.benchmark.train_classes[task]()
        self.env.set_task(self.benchmark.train_tasks[0])
        model = self.env.model
        camera = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "corner2")
        model.cam_pos[camera] = CORNER2_POSITION
        if args.fast_render:
            model.vis.quality.offsamples = 0
        self.renderer = mujoco.Renderer(model, args.render_size, args.render_size)
        self.task, self.args = task, args

    def episode(self, index: int) -> MetaWorldRollout:
        # Each of MT1's 50 train tasks is one fixed object/goal placement: episode i gets the
        # i-th (seeded by --seed), so reruns see the same scenes.
        variants = self.benchmark.train_tasks
        self.env.set_task(variants[index % len(variants)])
        obs, _ = self.env.reset(seed=self.args.seed + index)
        return MetaWorldRollout(self, obs)

    def close(self) -> None:
        self.renderer.close()
        self.env.close()


class MetaWorldRollout:
    def __init__(self, task: MetaWorldTask, obs: np.ndarray) -> None:
        self.task, self.obs = task, obs
        env = task.env
        self.control_period_s = env.frame_skip * float(env.model.opt.timestep)

    def observe(self) -> tuple[dict[str, Any], np.ndarray]:
        import mujoco
        from openpi_client import image_tools

        args, renderer, env = self.task.args, self.task.renderer, self.task.env
        views = []
        for camera in args.cameras:
            renderer.update_scene(env.data, camera=camera)
            if args.fast_render:
                renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
                renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
            image = renderer.render()
            if camera in ROTATED_CAMERAS:
                image = image[::-1, ::-1]
            views.append(
                image_tools.resize_with_pad(np.ascontiguousarray(image), args.resize_size, args.resize_size)
            )
        obs = {key: view for key, view in zip(VIEW_KEYS, views, strict=False)}
        obs["observation/state"] = np.asarray(self.obs[:4], dtype=np.float32)
        obs["prompt"] = TASK_INSTRUCTIONS[self.task.task]
        return obs, np.concatenate(views, axis=1)

    def act(self, action: np.ndarray) -> bool:
        self.obs, _, _, _, info = self.task.env.step(
            to_metaworld_action(np.asarray(action, dtype=np.float64), self.task.args.position_scale)
        )
        return bool(info.get("success", 0.0))


def run(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    if args.list_tasks:
        for task, instruction in TASK_INSTRUCTIONS.items():
            print(f"{task:<30} {instruction}")
        return
    gl = sim_eval.select_headless_gl()
    tasks = check_args(args)
    args.out = args.out or sim_eval.default_out_dir("metaworld")
    client = sim_eval.connect(args)
    envs: dict[str, MetaWorldTask] = {}

    def make_rollout(task: str, index: int) -> MetaWorldRollout:
        if task not in envs:
            envs[task] = MetaWorldTask(task, args)
        return envs[task].episode(index)

    try:
        episodes = sim_eval.run_tasks(tasks, make_rollout, client, args)
    finally:
        for env in envs.values():
            env.close()
    summary = sim_eval.summarize(
        episodes,
        simulator="metaworld",
        args=args,
        metadata=client.get_server_metadata(),
        extra={"mujoco_gl": gl, "instructions": {t: TASK_INSTRUCTIONS[t] for t in tasks}},
    )
    path = sim_eval.write_summary(summary, args.out)
    print(sim_eval.format_table(summary))
    print(f"summary: {path}" + ("" if args.no_video else f"; videos: {args.out / 'videos'}"))


if __name__ == "__main__":
    sim_eval.main_guard(run)

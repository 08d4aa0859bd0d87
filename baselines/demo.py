"""``coop-env demo``: a short obstacle-scenario episode, written as a PNG and an MP4.

For now the policy is hand-written: every base moves as a point rigidly attached to the object
would under the desired object twist (planar part: v + w_z x r, yaw rate w_z), and the arms stay
still. Driving the ensemble straight at the goal like this runs ``youbot_b`` into the obstacle,
which is what the cooperative TPIK policy (paper section 3) exists to avoid; it will replace
this policy.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np


def rigid_follow_action(obs: dict, obs_index: dict) -> dict:
    """Each base follows the desired object twist as if rigidly attached to the object."""
    actions = {}
    for agent, o in obs.items():
        xdot = o[obs_index["xdot_ref"]]
        x, y, psi = o[obs_index["base_pose"]]
        ox, oy = o[obs_index["object_pos"]][:2]
        wz = xdot[5]
        vx_w = xdot[0] - wz * (y - oy)
        vy_w = xdot[1] + wz * (x - ox)
        c, s = np.cos(psi), np.sin(psi)
        act = np.zeros(8)
        act[5] = c * vx_w + s * vy_w
        act[6] = -s * vx_w + c * vy_w
        act[7] = wz
        actions[agent] = act
    return actions


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="coop-env demo", description=__doc__.split("\n")[0])
    parser.add_argument("--out", default="out/demo", help="output folder (PNG, MP4)")
    parser.add_argument("--seconds", type=float, default=20.0, help="episode length limit [s]")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--fps", type=int, default=10, help="video frame rate (real time)")
    parser.add_argument("--n-agents", type=int, default=2)
    args = parser.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")

    import imageio.v2 as imageio

    import coop_env

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env = coop_env.parallel_env("obstacle", n_agents=args.n_agents, render_mode="rgb_array",
                                max_cycles=max(1, int(round(args.seconds * 100))))
    idx = env.unwrapped.obs_index
    obs, infos = env.reset(seed=args.seed)
    every = max(1, int(round(env.unwrapped.control_hz / args.fps)))
    frames = [env.render()]
    max_force = {a: 0.0 for a in env.possible_agents}
    min_clear = {a: infos[a]["clearance"] for a in env.possible_agents}
    cycles, end, t0 = 0, "max_cycles", time.perf_counter()
    while env.agents:
        obs, rew, term, trunc, infos = env.step(rigid_follow_action(obs, idx))
        cycles += 1
        for a, info in infos.items():
            max_force[a] = max(max_force[a], float(np.linalg.norm(info["grasp_wrench"][:3])))
            min_clear[a] = min(min_clear[a], info["clearance"])
            end = info.get("end_reason", end)
        if cycles % every == 0 or not env.agents:
            frames.append(env.render())
    wall = time.perf_counter() - t0
    png, mp4 = out / "obstacle_final.png", out / "obstacle.mp4"
    imageio.imwrite(png, frames[-1])
    imageio.mimwrite(mp4, frames, fps=args.fps, macro_block_size=16)
    env.close()
    info = infos[env.possible_agents[0]]
    print("coop-env demo: obstacle scenario, policy = bases follow the desired object twist, "
          "arms still")
    print(f"  simulated {cycles} control cycles ({info['time']:.2f} s) in {wall:.1f} s wall, "
          f"end: {end}")
    print(f"  goal error at end: dx={info['goal_error'][0]:+.3f} m dy={info['goal_error'][1]:+.3f}"
          f" m dyaw={info['goal_error'][2]:+.3f} rad")
    for a in env.possible_agents:
        print(f"  {a}: max grasp force {max_force[a]:.1f} N, min clearance {min_clear[a]:+.3f} m")
    print(f"  wrote {png} and {mp4} ({len(frames)} frames)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Reach probe for a robosuite arm: pick at the 10x10 grid's corners and centre and place back, for candidate
grid centres. ``python -m bench.reach Baxter --centres 0.55,-0.35 0.52,-0.35`` (ahead of the base, lateral, m).
What docs/arm.md reports for robots other than the Panda comes from this command."""

from __future__ import annotations

import argparse

import numpy as np

CELLS = [(0, 0), (9, 0), (0, 9), (9, 9), (5, 4)]


def probe(robot: str, cell_size: float, centre_from_base: tuple[float, float], gripper: str = "default") -> list[str]:
    """One outcome per probe cell: "ok", or the failing primitive and its reason."""
    from src.envs.arm.scene import REACH

    saved = REACH.get(robot)
    REACH[robot] = (0.0, 10.0)  # the probe is what measures the reach: do not reject the grid first
    try:
        return _probe(robot, cell_size, centre_from_base, gripper)
    finally:
        if saved is None:
            REACH.pop(robot)
        else:
            REACH[robot] = saved


def _probe(robot: str, cell_size: float, centre_from_base: tuple[float, float], gripper: str) -> list[str]:
    from src.envs.arm import primitives as P
    from src.envs.arm.env import build_scene

    origin = np.array([centre_from_base[0], centre_from_base[1]]) - cell_size * 4.5
    scene = build_scene(robot, 10, cell_size, grid_origin=(0.0, 0.0), gripper=gripper)
    base = np.asarray(scene.robots[0].base_pos)[:2]
    scene.close()
    scene = build_scene(robot, 10, cell_size, grid_origin=tuple(origin + [base[0], 0.0]), gripper=gripper)
    out = []
    try:
        for c in CELLS:
            other = (c[0], c[1] + 2) if c[1] < 8 else (c[0], c[1] - 2)
            scene.reset_to(c, other, (2, 2))
            picked = P.pick(scene, "A")
            if not picked.success:
                out.append("pick:" + picked.reason.split(" ")[0])
                continue
            placed = P.place(scene, c)
            out.append("ok" if placed.success else "place:" + placed.reason.split(" ")[0])
    finally:
        scene.close()
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("robot")
    p.add_argument("--cell", type=float, default=0.04)
    p.add_argument("--gripper", default="default")
    p.add_argument("--centres", nargs="+", required=True, help="ahead,lateral pairs in metres")
    args = p.parse_args(argv)
    for spec in args.centres:
        ahead, lateral = (float(v) for v in spec.split(","))
        try:
            result = probe(args.robot, args.cell, (ahead, lateral), args.gripper)
        except ValueError as exc:  # EnvConfigError: off the table
            print(f"{args.robot} centre ({ahead:+.2f}, {lateral:+.2f}): {str(exc).split(';')[0]}")
            continue
        print(f"{args.robot} centre ({ahead:+.2f}, {lateral:+.2f}): {sum(r == 'ok' for r in result)}/5 {result}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Meta-World rendering throughput on the CPU: MuJoCo's default settings vs gvl's.

Renders the same scenes from the same cameras twice in one run: once with the model's
own visual settings (shadow maps, 4x multisampling, floor reflections), once with
`gvl.sim.render.CameraRenderer` (all three off), and prints frames/s for each and the
speed-up ratio. Needs the `sim` extra and EGL (MUJOCO_GL=egl is set by gvl.sim).

    .venv/bin/python benchmarks/render_throughput.py [--frames 60] [--size 224]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

import gvl.sim  # noqa: F401  (chooses the EGL backend before MuJoCo loads)
from gvl.sim.render import DEFAULT_CAMERAS, CameraRenderer
from gvl.sim.rollout import make_env
from gvl.sim.tasks import TASKS

BENCH_TASKS = ("drawer-open", "pick-place", "assembly")


class DefaultRenderer:
    """MuJoCo's renderer with the model's visual settings untouched (what peers render with)."""

    def __init__(self, model, cameras, size):
        import mujoco

        self.cameras = cameras
        self.renderer = mujoco.Renderer(model, height=size, width=size)

    def render(self, data):
        images = {}
        for camera in self.cameras:
            self.renderer.update_scene(data, camera=camera)
            images[camera] = self.renderer.render()
        return images

    def close(self):
        self.renderer.close()


def frames_per_second(make_renderer, frames: int, size: int) -> float:
    """Camera frames rendered per second, over all benchmark tasks; physics excluded."""
    rendered, seconds = 0, 0.0
    rng = np.random.default_rng(0)
    for name in BENCH_TASKS:
        env = make_env(TASKS[name])
        env.reset()
        renderer = make_renderer(env.model, DEFAULT_CAMERAS, size)
        renderer.render(env.data)  # first frame uploads textures: not throughput
        for _ in range(frames):
            env.step(rng.uniform(-1, 1, size=4))
            start = time.perf_counter()
            renderer.render(env.data)
            seconds += time.perf_counter() - start
            rendered += len(DEFAULT_CAMERAS)
        renderer.close()
        env.close()
    return rendered / seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=40, help="time steps rendered per task (x3 cameras)")
    parser.add_argument("--size", type=int, default=224, help="image side in pixels")
    args = parser.parse_args()
    default = frames_per_second(DefaultRenderer, args.frames, args.size)
    fast = frames_per_second(lambda model, cams, size: CameraRenderer(model, cams, size, size), args.frames, args.size)
    print(f"{args.size}x{args.size}, cameras {', '.join(DEFAULT_CAMERAS)}, tasks {', '.join(BENCH_TASKS)}")
    print(f"MuJoCo defaults (shadows, 4x MSAA, reflections): {default:6.1f} frames/s")
    print(f"gvl CameraRenderer (all off):                    {fast:6.1f} frames/s")
    print(f"speed-up: {fast / default:.2f}x")


if __name__ == "__main__":
    main()

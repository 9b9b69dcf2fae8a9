"""Camera images of a Meta-World scene, made fast enough for CPU rendering.

There is no GPU here or in CI, so MuJoCo renders through EGL on Mesa's software
rasteriser. Shadow maps, multisampling and floor reflections cost most of that time
(measured: 6 -> 47 frames/s at 224x224 with all three off) and add nothing a value
function needs.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

# Meta-World's "corner" cameras are defined rolled by 180 degrees, so their raw images
# show the table at the top; these are turned the right way up.
UPSIDE_DOWN_CAMERAS = frozenset({"corner", "corner2", "corner3", "corner4"})
# The cameras every Meta-World v3 scene defines (assets/objects/assets/xyz_base.xml).
METAWORLD_CAMERAS: tuple[str, ...] = ("corner", "corner2", "corner3", "corner4", "topview", "behindGripper", "gripperPOV")
DEFAULT_CAMERAS: tuple[str, ...] = ("corner", "topview", "behindGripper")
DEFAULT_SIZE = 224


def make_cpu_friendly(model) -> None:
    """Switch off shadows and multisampling; must run before a renderer is made."""
    model.vis.quality.shadowsize = 0
    model.vis.quality.offsamples = 0


class CameraRenderer:
    """Renders the named cameras of one MuJoCo model at one size; close() frees the GL context."""

    def __init__(self, model, cameras: Sequence[str], width: int = DEFAULT_SIZE, height: int = DEFAULT_SIZE):
        import mujoco

        known = {model.camera(i).name for i in range(model.ncam)}
        missing = [c for c in cameras if c not in known]
        if missing:
            raise ValueError(f"unknown camera(s) {', '.join(missing)}; this scene has {', '.join(sorted(known))}")
        make_cpu_friendly(model)
        self.cameras = tuple(cameras)
        self._renderer = mujoco.Renderer(model, height=height, width=width)
        self._reflection = mujoco.mjtRndFlag.mjRND_REFLECTION

    def render(self, data) -> dict[str, np.ndarray]:
        """One RGB uint8 image (H, W, 3) per camera, upright."""
        images = {}
        for camera in self.cameras:
            self._renderer.update_scene(data, camera=camera)
            self._renderer.scene.flags[self._reflection] = 0
            image = self._renderer.render()
            images[camera] = np.ascontiguousarray(image[::-1, ::-1]) if camera in UPSIDE_DOWN_CAMERAS else image
        return images

    def close(self) -> None:
        self._renderer.close()

    def __enter__(self) -> "CameraRenderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

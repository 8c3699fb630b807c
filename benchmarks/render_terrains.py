"""Renders one picture of each ``sb3_rmbil/*`` terrain (Lin et al. ICRA 2021, Table "Robustness Environments Setting").

Usage (headless)::

    MUJOCO_GL=egl python benchmarks/render_terrains.py [--out docs/terrains] [--width 480] [--height 270]

Each picture is taken by a free camera pulled back from the start: the robot at ``x = 0`` on the flat patch, the
terrain from ``x = 1 m`` on (boxes in alternating shades; the incline in blue).  Slope pictures have a second panel at
``x = 40 m``, where the incline stands 0.35 m (0.5 deg) or 0.70 m (1 deg) above the flat floor plane.
"""

from __future__ import annotations

import argparse
import os
import zlib
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402

from sb3_rmbil.envs import TERRAIN_ENV_IDS  # noqa: E402

FAR_X = 40.0  # x of the right-hand slope panel

# One entry per picture panel (side by side): free-camera settings (MuJoCo ``mjvCamera`` fields).
PANELS: dict[str, list[dict[str, object]]] = {
    "uneven": [{"lookat": np.array([2.5, 0.0, 0.3]), "distance": 5.0, "azimuth": 55.0, "elevation": -18.0}],
    "slope": [
        {"lookat": np.array([1.5, 0.0, 0.5]), "distance": 5.5, "azimuth": 70.0, "elevation": -12.0},
        {"lookat": np.array([FAR_X, 0.0, 0.5]), "distance": 6.0, "azimuth": 75.0, "elevation": -15.0},
    ],
}


def write_png(path: Path, image: np.ndarray) -> None:
    """Writes an ``(H, W, 3)`` uint8 image as PNG with the standard library only."""
    height, width, _ = image.shape
    raw = b"".join(b"\x00" + image[row].astype(np.uint8).tobytes() for row in range(height))

    def chunk(tag: bytes, data: bytes) -> bytes:
        body = tag + data
        return len(data).to_bytes(4, "big") + body + zlib.crc32(body).to_bytes(4, "big")

    header = width.to_bytes(4, "big") + height.to_bytes(4, "big") + bytes([8, 2, 0, 0, 0])
    path.write_bytes(
        b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b"")
    )


def render(env_id: str, width: int, height: int, seed: int = 0) -> np.ndarray:
    """Resets ``env_id`` with ``seed`` and returns its picture: the panels of :data:`PANELS`, side by side."""
    panels = PANELS[TERRAIN_ENV_IDS[env_id]["terrain"]]
    images = []
    for i, camera in enumerate(panels):
        panel_width = width // len(panels) if i < len(panels) - 1 else width - (len(panels) - 1) * (width // len(panels))
        env = gym.make(
            env_id, render_mode="rgb_array", width=panel_width, height=height, camera_id=-1, default_camera_config=camera
        )
        try:
            env.reset(seed=seed)
            image = np.array(env.render(), dtype=np.uint8)
        finally:
            env.close()
        if i:
            image[:, :2] = 255  # white separator between panels
        images.append(image)
    return np.hstack(images)


def main() -> None:
    """Renders every registered terrain to ``<out>/<Name>.png``."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs" / "terrains")
    parser.add_argument("--width", type=int, default=480)
    parser.add_argument("--height", type=int, default=270)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for env_id in TERRAIN_ENV_IDS:
        path = args.out / f"{env_id.split('/')[1].removesuffix('-v0')}.png"
        write_png(path, render(env_id, args.width, args.height))
        print(f"{env_id} -> {path} ({path.stat().st_size} bytes)")


if __name__ == "__main__":
    main()

"""The video's 2-D overlays, drawn with PIL on the rendered frames: each arm's number at its
base, and (``output.video_layout: scene+path``) the path panel beside the scene.

The panel shows the payload's path in the plane it moves in, zoomed to the path: the desired
path, the trace, both points now, a scale bar, the current payload tracking error in mm, the
time, topology and leaders, and the faults in force.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib
import mujoco
import numpy as np
from PIL import Image, ImageDraw, ImageFont

from iiwa_coop.results.camera import project
from iiwa_coop.results.replay import (
    DESIRED_RGBA,
    LEADER_RGBA,
    MAX_PATH_SEGMENTS,
    TRACE_RGBA,
    Replay,
)

PATH_PANEL_SHARE = 0.4  # of the frame's width, for the path panel
PANEL_BG = (22, 26, 34)
PANEL_FG = (230, 230, 230)
PANEL_GRID = (70, 76, 88)
FONT_FILE = Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"
MAX_ARM_NUMBERS = 20  # more arms: arm 1 and every 10th are numbered
MAX_FAULT_LINES = 3
FAULT_RGB = (255, 120, 100)


def scene_width(width: int, layout: str) -> int:
    """Pixels of the frame's width given to the 3-D scene; the rest is the path panel."""
    return width if layout == "scene" else width - round(PATH_PANEL_SHARE * width)


def path_plane_axes(r_d: np.ndarray) -> tuple[int, int, int]:
    """The task axes ordered by how far the desired path moves along them: the two of the
    plane first (in x, y, z order), then the third."""
    order = np.argsort(-np.ptp(r_d, axis=0), kind="stable")
    a, b = sorted(order[:2])
    return int(a), int(b), int(order[2])


def _font(size_px: float) -> ImageFont.FreeTypeFont:
    return ImageFont.truetype(str(FONT_FILE), max(8, round(size_px)))


def _rgb(rgba: np.ndarray) -> tuple[int, int, int]:
    r, g, b = (round(255 * float(c)) for c in rgba[:3])
    return r, g, b


def arm_number_positions(replay: Replay) -> np.ndarray:
    """(N, 3) where each arm's number is written: on the floor, just outside its base."""
    centre = replay.base_pos.mean(axis=0)
    outward = replay.base_pos - centre
    norm = np.linalg.norm(outward, axis=1, keepdims=True)
    outward = np.divide(outward, norm, out=np.zeros_like(outward), where=norm > 0)
    return replay.base_pos + 0.24 * outward


class ArmNumbers:
    """Each arm's 1-based number drawn at its base, the leaders' in the leader colour."""

    def __init__(self, replay: Replay, height_px: int) -> None:
        n = len(replay.base_pos)
        self.shown = [i for i in range(n) if n <= MAX_ARM_NUMBERS or i == 0 or (i + 1) % 10 == 0]
        self.world = arm_number_positions(replay)[self.shown]
        self.font = _font(height_px / 26)
        self.pixels: np.ndarray | None = None

    def place(self, glcam: mujoco.MjvGLCamera, fovy_deg: float, width: int, height: int) -> None:
        """Project the numbers once, with the camera the first frame was drawn with."""
        eye = np.array(glcam.pos, float)
        forward, up = np.array(glcam.forward, float), np.array(glcam.up, float)
        self.pixels = project(self.world, eye, forward, up, fovy_deg, width, height)

    def draw(self, image: Image.Image, leaders: np.ndarray) -> None:
        if self.pixels is None:
            return
        draw = ImageDraw.Draw(image)
        for arm, (x, y) in zip(self.shown, self.pixels, strict=True):
            colour = _rgb(LEADER_RGBA) if leaders[arm] else (255, 255, 255)
            draw.text(
                (x, y),
                str(arm + 1),
                font=self.font,
                fill=colour,
                anchor="mm",
                stroke_width=3,
                stroke_fill=(0, 0, 0),
            )


def nice_length_m(at_most_m: float) -> float:
    """The largest 1, 2 or 5 times a power of ten that is at most ``at_most_m``."""
    decade = 10.0 ** np.floor(np.log10(at_most_m))
    return float(max(m * decade for m in (1.0, 2.0, 5.0) if m * decade <= at_most_m))


class PathPanel:
    """The video's right-hand panel: the payload's path in its plane, zoomed to it.

    A static background (title, frame, desired path, scale bar, legend) is drawn once; each
    frame adds the trace so far, the desired point and the payload now, the payload tracking error
    in mm, and the time, topology and leaders."""

    def __init__(self, replay: Replay, width: int, height: int) -> None:
        self.replay, self.width, self.height = replay, width, height
        a, b, _ = path_plane_axes(replay.desired_path - replay.desired_path[0])
        self.axes = (a, b)
        unit = min(width / 256, height / 480)
        self.unit = unit
        self.fonts = {key: _font(size * unit) for key, size in (("s", 13), ("m", 15), ("l", 22))}
        pad = 10 * unit
        self.box = (
            pad,
            86 * unit,
            width - pad,
            min(height - 150 * unit, 86 * unit + width - 2 * pad),
        )
        points = np.concatenate(
            [replay.desired_path[:, self.axes], replay.payload_pos[:, self.axes]]
        )
        lo, hi = points.min(axis=0), points.max(axis=0)
        centre, half = 0.5 * (lo + hi), 0.5 * float(max((hi - lo).max(), 1e-3))
        x0, y0, x1, y1 = self.box
        self.scale_px_per_m = 0.86 * min(x1 - x0, y1 - y0) / (2 * half)
        self.centre_m, self.centre_px = centre, (0.5 * (x0 + x1), 0.5 * (y0 + y1))
        self.background = self._background()
        self.error_mm = 1e3 * np.linalg.norm(replay.payload_pos - replay.desired_pos, axis=1)

    def to_px(self, points: np.ndarray) -> list[tuple[float, float]]:
        rel = (np.asarray(points)[:, self.axes] - self.centre_m) * self.scale_px_per_m
        return [(self.centre_px[0] + u, self.centre_px[1] - v) for u, v in rel]

    def _background(self) -> Image.Image:
        image = Image.new("RGB", (self.width, self.height), PANEL_BG)
        draw = ImageDraw.Draw(image)
        names = "xyz"
        a, b = self.axes
        view = "top view" if (a, b) == (0, 1) else "side view"
        draw.text(
            (self.width / 2, 6 * self.unit),
            f"payload path, {view} ({names[a]}-{names[b]})",
            font=self.fonts["s"],
            fill=PANEL_FG,
            anchor="mt",
        )
        draw.rectangle(self.box, outline=PANEL_GRID, width=1)
        draw.line(
            self.to_px(self.replay.desired_path),
            fill=_rgb(DESIRED_RGBA),
            width=max(2, round(2 * self.unit)),
            joint="curve",
        )
        self._scale_bar(draw)
        self._legend(draw)
        return image

    def _scale_bar(self, draw: ImageDraw.ImageDraw) -> None:
        box_w_m = (self.box[2] - self.box[0]) / self.scale_px_per_m
        length_m = nice_length_m(0.4 * box_w_m)
        x0, y = self.box[0] + 8 * self.unit, self.box[3] - 10 * self.unit
        x1 = x0 + length_m * self.scale_px_per_m
        draw.line([(x0, y), (x1, y)], fill=PANEL_FG, width=max(2, round(2 * self.unit)))
        draw.text(
            (0.5 * (x0 + x1), y - 4 * self.unit),
            f"{1e3 * length_m:g} mm",
            font=self.fonts["s"],
            fill=PANEL_FG,
            anchor="mb",
        )

    def _legend(self, draw: ImageDraw.ImageDraw) -> None:
        y = self.height - 22 * self.unit
        x = 12 * self.unit
        for label, colour, width in (("desired", DESIRED_RGBA, 2), ("payload", TRACE_RGBA, 5)):
            draw.line(
                [(x, y), (x + 22 * self.unit, y)],
                fill=_rgb(colour),
                width=max(1, round(width * self.unit)),
            )
            draw.text(
                (x + 28 * self.unit, y), label, font=self.fonts["s"], fill=PANEL_FG, anchor="lm"
            )
            x += 120 * self.unit

    def draw(self, k: int) -> np.ndarray:
        """Frame k's panel, (height, width, 3) uint8."""
        image = self.background.copy()
        draw = ImageDraw.Draw(image)
        self._draw_path(draw, k)
        self._draw_text(draw, k)
        return np.asarray(image)

    def _draw_path(self, draw: ImageDraw.ImageDraw, k: int) -> None:
        replay, r = self.replay, 5 * self.unit
        stride = max(1, -(-(k + 1) // MAX_PATH_SEGMENTS))
        trace = np.concatenate(
            [replay.payload_pos[: k + 1 : stride], replay.payload_pos[k : k + 1]]
        )
        width = max(2, round(4 * self.unit))
        draw.line(self.to_px(trace), fill=_rgb(TRACE_RGBA), width=width, joint="curve")
        (dx, dy), (px, py) = self.to_px(np.stack([replay.desired_pos[k], replay.payload_pos[k]]))
        draw.ellipse((dx - r, dy - r, dx + r, dy + r), outline=_rgb(DESIRED_RGBA), width=2)
        draw.ellipse((px - r, py - r, px + r, py + r), fill=_rgb(TRACE_RGBA), outline=(0, 0, 0))

    def _draw_text(self, draw: ImageDraw.ImageDraw, k: int) -> None:
        """Time, topology and leaders above the path; the error and any fault below it."""
        replay, u, fonts = self.replay, self.unit, self.fonts
        left, right = 12 * u, self.width - 12 * u
        draw.text((left, 28 * u), f"t = {replay.t_s[k]:.2f} s", font=fonts["m"], fill=PANEL_FG)
        topology = f"topology {replay.topology[k] + 1}"
        draw.text((right, 28 * u), topology, font=fonts["m"], fill=PANEL_FG, anchor="ra")
        leaders = ", ".join(str(i + 1) for i in np.flatnonzero(replay.leaders[k]))
        leaders = self.fit(f"leaders {leaders}", fonts["m"])
        draw.text((left, 52 * u), leaders, font=fonts["m"], fill=_rgb(LEADER_RGBA))
        y = self.box[3] + 14 * u
        draw.text((left, y), "payload tracking error now", font=fonts["s"], fill=PANEL_FG)
        error = f"{self.error_mm[k]:.3f} mm"
        draw.text((left, y + 18 * u), error, font=fonts["l"], fill=_rgb(TRACE_RGBA))
        for n, label in enumerate(replay.faults[k][:MAX_FAULT_LINES]):
            line = self.fit(label, fonts["s"])
            draw.text((left, y + (50 + 17 * n) * u), line, font=fonts["s"], fill=FAULT_RGB)

    def fit(self, text: str, font: ImageFont.FreeTypeFont) -> str:
        """``text`` cut short with an ellipsis to fit the panel's width."""
        room = self.width - 24 * self.unit
        if font.getlength(text) <= room:
            return text
        while text and font.getlength(text + "…") > room:
            text = text[:-1]
        return text.rstrip(", ") + "…"

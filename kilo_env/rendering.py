"""Rendering of a Kilobot swarm on its light field: RGB frames, a live window, animations.

- :class:`Renderer` turns robot positions and estimates into an ``(S, S, 3)`` uint8 frame:
  the field as a dim warm-grey background with its ground-truth mean contour
  (``field == z_gt``, magenta) and the ROI square (dashed), links as thin lines, robots as
  anti-aliased disks of their true radius coloured by their estimate (viridis over 0..1023),
  a header ``t = 123 s`` and a colour bar. Robots outside the view are drawn clamped to its
  edge with a red outline, so nobody vanishes. The background is computed once and reused
  unless ``field.time_varying``.
- :class:`HumanWindow` shows frames in a pygame window (imported lazily); on a headless
  machine it warns once and does nothing.
- :func:`save_animation` writes frames as a looping GIF, a PNG (the last frame) or, when
  imageio with ffmpeg is installed, an MP4; atomically.

Only numpy and pillow are needed at import time.
"""

from __future__ import annotations

import math
import os
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from kilo_env.atomic import atomic_path
from kilo_env.checks import is_int, is_number, number_above
from kilo_env.fields import LIGHT_MAX, ROI_HALF_WIDTH_M, Field, make_field

__all__ = ["VIRIDIS_STOPS", "HumanWindow", "Renderer", "colormap", "save_animation"]

VIRIDIS_STOPS = np.array(
    [
        (68, 1, 84),
        (71, 45, 123),
        (59, 82, 139),
        (44, 114, 142),
        (33, 145, 140),
        (40, 174, 128),
        (94, 201, 98),
        (173, 220, 48),
        (253, 231, 37),
    ],
    dtype=np.float64,
)
"""Nine evenly spaced stops of matplotlib's viridis (RGB, 0..255)."""

_LUT_SIZE = 1024
_LUT = np.stack(
    [
        np.interp(
            np.linspace(0.0, 1.0, _LUT_SIZE),
            np.linspace(0.0, 1.0, len(VIRIDIS_STOPS)),
            VIRIDIS_STOPS[:, k],
        )
        for k in range(3)
    ],
    axis=-1,
)
_LUT_U8 = np.round(_LUT).astype(np.uint8)

# Colours (RGB).
_BG_DARK = np.array([16.0, 17.0, 22.0])
_BG_SPAN = np.array([150.0, 140.0, 108.0])  # added at full light: a dim warm grey
_CONTOUR = np.array([255.0, 70.0, 200.0])
_ROI = (205, 205, 205)
_LINK = (225, 230, 240)
_OUTLINE = np.array([12.0, 12.0, 16.0])
_OFF_VIEW = np.array([235.0, 25.0, 25.0])
_TEXT = (240, 240, 240)


def colormap(values: np.ndarray) -> np.ndarray:
    """Viridis colours ``(..., 3)`` uint8 for light values ``(...)`` over 0..1023 (clipped)."""
    v = np.nan_to_num(np.asarray(values, dtype=np.float64), nan=0.0)
    idx = np.rint(np.clip(v, 0.0, LIGHT_MAX) * ((_LUT_SIZE - 1) / LIGHT_MAX)).astype(np.intp)
    return _LUT_U8[idx]


def _font(size: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    try:
        return ImageFont.load_default(size=size)
    except (TypeError, ValueError, OSError):  # old Pillow or no FreeType: the bitmap font
        return ImageFont.load_default()


class Renderer:
    """Draws frames of a swarm on ``field``.

    Args:
        field: a :class:`~kilo_env.fields.Field` (or anything ``make_field`` accepts).
        size_px: side of the square frame in pixels.
        extent_m: the view is the square ``[-extent_m, extent_m]^2`` (+y up).
        roi_half_width_m: half side of the ROI square that is outlined.
        r_robot_m: robot radius; disks are drawn at this radius (at least 3 px).
    """

    def __init__(
        self,
        field: Any,
        size_px: int = 480,
        extent_m: float = 0.7,
        roi_half_width_m: float = ROI_HALF_WIDTH_M,
        r_robot_m: float = 0.0165,
    ) -> None:
        self.field: Field = make_field(field)
        if not is_int(size_px):
            raise ValueError(f"size_px must be an integer, got {size_px!r}")
        if not 64 <= int(size_px) <= 8192:
            raise ValueError(f"size_px must be in [64, 8192], got {size_px}")
        self.size_px = int(size_px)
        self.extent_m = float(number_above("extent_m", extent_m, 0))
        self.roi_half_width_m = float(number_above("roi_half_width_m", roi_half_width_m, 0))
        self.r_robot_m = float(number_above("r_robot_m", r_robot_m, 0))
        self.px_per_m = self.size_px / (2.0 * self.extent_m)
        self.r_robot_px = max(3.0, self.r_robot_m * self.px_per_m)

        s = self.size_px
        self._font = _font(max(10, round(s / 36)))
        self._small_font = _font(max(9, round(s / 48)))
        self._header_y = max(3, s // 120)

        # Pixel-centre coordinates of the view, metres.
        c = -self.extent_m + (np.arange(s) + 0.5) / self.px_per_m
        xx, yy = np.meshgrid(c, -c)  # row 0 is the top (y = +extent)
        self._grid = np.stack([xx, yy], axis=-1)

        # Disk sprites: offsets of a (K, K) patch around each robot.
        r = self.r_robot_px
        self._patch = int(math.ceil(2.0 * r + 3.0))
        self._offsets = np.arange(self._patch, dtype=np.float64) + 0.5

        self._glyphs: dict[tuple[int, str], Any] = {}
        self._bg_key: float | None = None
        self._bg_array: np.ndarray | None = None

    def set_field(self, field: Any) -> None:
        """Draw ``field`` from now on (the background is recomputed if it changed)."""
        field = make_field(field)
        if field is not self.field:
            self.field = field
            self._bg_array = None
            self._bg_key = None

    # ------------------------------------------------------------------ background

    def background(self, t_s: float = 0.0) -> np.ndarray:
        """The background (field, mean contour, ROI, colour bar) at time ``t_s``, a
        read-only ``(S, S, 3)`` uint8 array. Cached: the same object is returned for every
        ``t_s`` unless the field is time-varying (then for the same ``t_s`` only)."""
        self._ensure_background(t_s)
        assert self._bg_array is not None
        return self._bg_array

    def _ensure_background(self, t_s: float) -> None:
        key = float(t_s) if self.field.time_varying else 0.0
        if self._bg_array is None or self._bg_key != key:
            arr = self._compute_background(key)
            arr.setflags(write=False)
            self._bg_array = arr
            self._bg_key = key

    def _compute_background(self, t_s: float) -> np.ndarray:
        s = self.size_px
        values = np.asarray(self.field(self._grid, t_s), dtype=np.float64)
        if values.shape != (s, s):
            raise ValueError(
                f"field {self.field.name!r} returned shape {values.shape} for a ({s}, {s}, 2) "
                f"grid of points; expected ({s}, {s})"
            )
        values = np.clip(np.nan_to_num(values, nan=0.0), 0.0, LIGHT_MAX).astype(np.float32)
        z = float(self.field.z_gt(t_s))

        # Mean contour, anti-aliased: distance to the level set ~ |v - z| / |grad v| [px].
        gy, gx = np.gradient(values)
        grad = np.hypot(gx, gy)
        with np.errstate(divide="ignore", invalid="ignore"):
            dist = np.abs(values - np.float32(z)) / grad
        alpha = np.where(grad > 1e-6, np.clip(1.6 - dist, 0.0, 1.0), 0.0).astype(np.float32)
        alpha *= 0.95

        # Channel by channel (fast contiguous loops): dim warm grey, then the contour on top.
        g = values * np.float32(1.0 / LIGHT_MAX)
        rgb = np.empty((s, s, 3), dtype=np.uint8)
        for c in range(3):  # every term stays within 0..255
            ch = np.float32(_BG_DARK[c]) + g * np.float32(_BG_SPAN[c])
            ch += alpha * (np.float32(_CONTOUR[c]) - ch)
            ch += np.float32(0.5)
            rgb[..., c] = ch

        # ROI outline, dashed (6 px on, 4 px off).
        h = self.roi_half_width_m
        lo = int(round((self.extent_m - h) * self.px_per_m))
        hi = int(round((self.extent_m + h) * self.px_per_m)) - 1
        dash = (np.arange(s) % 10) < 6
        span = np.zeros(s, dtype=bool)
        span[max(lo, 0) : min(hi, s - 1) + 1] = True
        on = dash & span
        for k in (lo, hi):
            if 0 <= k < s:
                rgb[k, on] = _ROI
                rgb[on, k] = _ROI

        self._draw_colorbar(rgb, z)
        return rgb

    def _draw_colorbar(self, out: np.ndarray, z: float) -> None:
        s = self.size_px
        w = max(6, s // 48)
        x1 = s - max(6, s // 60)  # exclusive
        x0 = x1 - w
        y0 = self._header_y + max(14, s // 24)
        y1 = y0 + int(s * 0.36)  # exclusive
        frame = (200, 200, 200)
        out[y0 - 1 : y1 + 1, x0 - 1 : x1 + 1] = frame
        out[y0:y1, x0:x1] = colormap(np.linspace(LIGHT_MAX, 0.0, y1 - y0))[:, None, :]
        yz = y1 - 1 - round((y1 - y0 - 1) * min(max(z, 0.0), LIGHT_MAX) / LIGHT_MAX)
        out[max(yz - 1, 0) : yz + 1, x0 - 4 : x1 + 3] = _CONTOUR.astype(np.uint8)
        small = self._small_font
        for text, y in (("1023", y0), ("0", y1), ("mean", yz)):
            width = self._text_width(text, small)
            height = self._text_height(small)
            top = min(max(y - height // 2, 0), s - height)
            self._draw_text(out, x0 - 6 - width, top, text, small)

    # ------------------------------------------------------------------ frames

    def to_pixels(self, positions: np.ndarray) -> np.ndarray:
        """Continuous pixel coordinates ``(..., 2)`` (column, row) of ``positions`` [m]."""
        p = np.asarray(positions, dtype=np.float64)
        col = (p[..., 0] + self.extent_m) * self.px_per_m
        row = (self.extent_m - p[..., 1]) * self.px_per_m
        return np.stack([col, row], axis=-1)

    def frame(
        self,
        positions: np.ndarray,
        estimates: np.ndarray,
        links: tuple[np.ndarray, np.ndarray] | np.ndarray | None = None,
        t_s: float = 0.0,
        title: str | None = None,
    ) -> np.ndarray:
        """An ``(S, S, 3)`` uint8 RGB frame.

        Args:
            positions: ``(N, 2)`` robot centres [m], finite.
            estimates: ``(N,)`` the robots' estimates [sensor units], finite; the fill
                colour (viridis over 0..1023, clipped).
            links: linked pairs as ``(i, j)`` integer arrays of equal length (or an
                ``(M, 2)`` array), indices into ``positions``; drawn as thin lines.
            t_s: simulated time [s], shown in the header and used for time-varying fields.
            title: optional text shown before the time.
        """
        pos, est, (li, lj) = self._validate(positions, estimates, links, t_s)
        self._ensure_background(t_s)
        assert self._bg_array is not None
        out = self._bg_array.copy()

        s = self.size_px
        r = self.r_robot_px
        px = self.to_pixels(pos)
        off_view = np.any(np.abs(pos) > self.extent_m, axis=1)
        # Clamp robots beyond the view so that their whole disk sits at the edge.
        lo, hi = r + 1.0, s - r - 1.0
        px = np.where(off_view[:, None], np.clip(px, lo, hi), px)

        if len(li):
            self._draw_links(out, px[li], px[lj])
        header = f"t = {float(t_s):.0f} s"
        if title:
            header = f"{title}   {header}"
        self._draw_text(out, 6, self._header_y, header)
        if len(pos):
            self._draw_robots(out, px, colormap(est).astype(np.float32), off_view)
        return out

    def _draw_links(self, out: np.ndarray, a: np.ndarray, b: np.ndarray) -> None:
        """1-px segments from ``a`` to ``b`` ``(M, 2)`` [px], blended at 65 % opacity."""
        s = self.size_px
        d = b - a
        n = np.ceil(np.abs(d).max(axis=1)).astype(np.int64) + 1  # samples per segment
        seg = np.repeat(np.arange(len(a)), n)
        start = np.cumsum(n) - n
        step = np.arange(int(n.sum())) - start[seg]
        t = step / np.maximum(n - 1, 1)[seg]
        cols = np.floor(a[seg, 0] + t * d[seg, 0]).astype(np.intp)
        rows = np.floor(a[seg, 1] + t * d[seg, 1]).astype(np.intp)
        inside = (cols >= 0) & (cols < s) & (rows >= 0) & (rows < s)
        rows, cols = rows[inside], cols[inside]
        dst = out[rows, cols].astype(np.float32)
        out[rows, cols] = (dst + 0.65 * (np.asarray(_LINK, np.float32) - dst) + 0.5).astype(
            np.uint8
        )

    def _glyph(self, ch: str, font: Any) -> tuple[np.ndarray, np.ndarray, int, int, float]:
        """Cached sprite of one character: fill and halo alpha masks, offsets, advance."""
        key = (id(font), ch)
        cached = self._glyphs.get(key)
        if cached is not None:
            return cached
        left, top, right, bottom = font.getbbox(ch)
        pad = 2
        w, h = max(1, right - left) + 2 * pad, max(1, bottom - top) + 2 * pad
        img = Image.new("L", (w, h), 0)
        ImageDraw.Draw(img).text((pad - left, pad - top), ch, fill=255, font=font)
        fill = np.asarray(img, dtype=np.float32) / 255.0
        halo = fill.copy()  # a 2-px dark halo keeps text readable on any background
        for dy in range(-pad, pad + 1):
            for dx in range(-pad, pad + 1):
                if dx * dx + dy * dy <= pad * pad + 1:
                    halo = np.maximum(halo, np.roll(np.roll(fill, dy, axis=0), dx, axis=1))
        glyph = (fill, np.minimum(1.0, 1.5 * halo), left - pad, top - pad, font.getlength(ch))
        if len(self._glyphs) < 1024:
            self._glyphs[key] = glyph
        return glyph

    def _text_width(self, text: str, font: Any) -> int:
        return int(round(sum(self._glyph(ch, font)[4] for ch in text)))

    @staticmethod
    def _text_height(font: Any) -> int:
        left, top, right, bottom = font.getbbox("0")
        return bottom

    def _draw_text(self, out: np.ndarray, x: float, y: int, text: str, font: Any = None) -> None:
        """White text with a dark halo at pen position ``(x, y)`` (top-left), in place."""
        font = self._font if font is None else font
        s = self.size_px
        placed = []
        for ch in text:
            glyph = self._glyph(ch, font)
            placed.append((int(round(x)) + glyph[2], y + glyph[3], glyph))
            x += glyph[4]
        white = np.asarray(_TEXT, dtype=np.float32)
        for layer in (1, 0):  # all halos first, then all fills
            for gx, gy, glyph in placed:
                mask = glyph[layer]
                h, w = mask.shape
                ca, cb, ra, rb = max(gx, 0), min(gx + w, s), max(gy, 0), min(gy + h, s)
                if ca >= cb or ra >= rb:
                    continue
                m = mask[ra - gy : rb - gy, ca - gx : cb - gx, None]
                dst = out[ra:rb, ca:cb].astype(np.float32)
                target = white if layer == 0 else np.float32(0.0)
                out[ra:rb, ca:cb] = (dst + m * (target - dst) + 0.5).astype(np.uint8)

    def _draw_robots(
        self, out: np.ndarray, px: np.ndarray, fill: np.ndarray, off_view: np.ndarray
    ) -> None:
        """Anti-aliased disks with an outline (red when off view), all robots at once."""
        s = self.size_px
        r = self.r_robot_px
        k = self._patch
        origin = np.floor(px - (k - 1) / 2.0).astype(np.intp)  # (N, 2) top-left col, row
        dx = origin[:, 0, None] + self._offsets[None, :] - px[:, 0, None]  # (N, K)
        dy = origin[:, 1, None] + self._offsets[None, :] - px[:, 1, None]
        d = np.sqrt(dx[:, None, :] ** 2 + dy[:, :, None] ** 2)  # (N, K rows, K cols)
        width = np.where(off_view, max(2.0, 0.3 * r), max(1.0, 0.18 * r))
        outer = np.clip(r + 0.5 - d, 0.0, 1.0).astype(np.float32)
        inner = np.clip(r - width[:, None, None] + 0.5 - d, 0.0, 1.0).astype(np.float32)
        rows = np.broadcast_to(origin[:, 1, None, None] + np.arange(k)[None, :, None], d.shape)
        cols = np.broadcast_to(origin[:, 0, None, None] + np.arange(k)[None, None, :], d.shape)
        keep = (outer > 0) & (rows >= 0) & (rows < s) & (cols >= 0) & (cols < s)
        n_idx = np.broadcast_to(np.arange(len(px))[:, None, None], d.shape)[keep]
        rows, cols, a, f = rows[keep], cols[keep], outer[keep, None], inner[keep, None]
        edge = np.where(off_view[:, None], _OFF_VIEW, _OUTLINE).astype(np.float32)[n_idx]
        color = edge + f * (fill[n_idx] - edge)
        dst = out[rows, cols].astype(np.float32)
        # Robots never overlap, so each disk pixel is written once (later robots win ties).
        out[rows, cols] = (dst + a * (color - dst) + 0.5).astype(np.uint8)

    def _validate(
        self, positions: Any, estimates: Any, links: Any, t_s: Any
    ) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
        try:
            pos = np.asarray(positions, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"positions must be a numeric (N, 2) array: {exc}") from None
        if pos.ndim != 2 or pos.shape[1] != 2:
            raise ValueError(f"positions must have shape (N, 2), got {pos.shape}")
        bad = np.flatnonzero(~np.all(np.isfinite(pos), axis=1))
        if len(bad):
            raise ValueError(
                f"positions must be finite; robots {bad[:10].tolist()}"
                f"{' ...' if len(bad) > 10 else ''} have non-finite positions "
                f"{pos[bad[:3]].tolist()}"
            )
        n = len(pos)
        try:
            est = np.asarray(estimates, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"estimates must be a numeric (N,) array: {exc}") from None
        if est.shape != (n,):
            raise ValueError(
                f"estimates must have shape ({n},) to match positions, got {est.shape}"
            )
        bad = np.flatnonzero(~np.isfinite(est))
        if len(bad):
            raise ValueError(
                f"estimates must be finite; robots {bad[:10].tolist()} have non-finite estimates"
            )
        if not is_number(t_s):
            raise ValueError(f"t_s must be a number, got {t_s!r}")
        if not math.isfinite(float(t_s)):
            raise ValueError(f"t_s must be finite, got {t_s!r}")
        return pos, est, self._validate_links(links, n)

    @staticmethod
    def _validate_links(links: Any, n: int) -> tuple[np.ndarray, np.ndarray]:
        empty = np.zeros(0, dtype=np.intp)
        if links is None:
            return empty, empty
        if isinstance(links, np.ndarray):
            if links.size == 0:
                return empty, empty
            if links.ndim != 2 or links.shape[1] != 2:
                raise ValueError(
                    f"links must be a pair (i, j) of index arrays or an (M, 2) array, "
                    f"got an array of shape {links.shape}"
                )
            parts = (links[:, 0], links[:, 1])
        elif isinstance(links, tuple | list) and len(links) == 2:
            parts = (np.asarray(links[0]), np.asarray(links[1]))
        else:
            raise ValueError(
                f"links must be a pair (i, j) of index arrays or an (M, 2) array, got {links!r}"
            )
        i, j = parts
        if i.shape != j.shape or i.ndim != 1:
            raise ValueError(
                f"links i and j must be 1-D arrays of the same length, got shapes "
                f"{i.shape} and {j.shape}"
            )
        if i.size == 0:
            return empty, empty
        if i.dtype.kind not in "iu" or j.dtype.kind not in "iu":
            raise ValueError(f"links must hold integer indices, got {i.dtype} and {j.dtype}")
        i, j = i.astype(np.intp), j.astype(np.intp)
        if min(i.min(), j.min()) < 0 or max(i.max(), j.max()) >= n:
            raise ValueError(f"links must index robots 0..{n - 1}, got indices out of range")
        return i, j


# ---------------------------------------------------------------------- live window


def _check_frame(frame: Any) -> np.ndarray:
    arr = np.asarray(frame)
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.shape[0] < 1 or arr.shape[1] < 1:
        raise ValueError(f"a frame must be an (H, W, 3) RGB array, got shape {arr.shape}")
    if arr.dtype != np.uint8:
        raise ValueError(f"a frame must have dtype uint8, got {arr.dtype}")
    return arr


def _no_display_reason() -> str | None:
    if not sys.platform.startswith("linux"):
        return None
    if os.environ.get("SDL_VIDEODRIVER"):
        return None
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return None
    return "no display (DISPLAY, WAYLAND_DISPLAY and SDL_VIDEODRIVER are unset)"


class HumanWindow:
    """A pygame window showing frames; opened on the first :meth:`show`.

    On a machine without a display, without pygame, or when pygame cannot open a window,
    it warns once (``RuntimeWarning``) and every call becomes a no-op. Closing the window
    with its close button also turns it into a no-op.
    """

    def __init__(self, title: str = "kilo_env") -> None:
        self.title = str(title)
        self._pygame: Any = None
        self._screen: Any = None
        self._size: tuple[int, int] | None = None
        self._disabled = False

    @property
    def is_open(self) -> bool:
        """Whether a window is currently open."""
        return self._screen is not None

    @property
    def disabled(self) -> bool:
        """Whether the window gave up (headless, no pygame, closed by the user)."""
        return self._disabled

    def _disable(self, reason: str) -> None:
        self._disabled = True
        warnings.warn(
            f"HumanWindow: cannot show frames ({reason}); rendering to the screen is disabled. "
            "Use render_mode='rgb_array' or save_animation() instead.",
            RuntimeWarning,
            stacklevel=3,
        )

    def _open(self, size: tuple[int, int]) -> bool:
        if self._pygame is None:
            reason = _no_display_reason()
            if reason is not None:
                self._disable(reason)
                return False
            os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
            try:
                import pygame
            except ImportError as exc:
                self._disable(f"pygame is not installed: {exc}; pip install pygame")
                return False
            self._pygame = pygame
        pygame = self._pygame
        try:
            if not pygame.display.get_init():
                pygame.display.init()
            self._screen = pygame.display.set_mode(size)
            pygame.display.set_caption(self.title)
        except Exception as exc:  # pygame.error and whatever a broken driver raises
            self._screen = None
            self._disable(f"pygame could not open a window: {exc}")
            return False
        self._size = size
        return True

    def show(self, frame: np.ndarray) -> None:
        """Show one ``(H, W, 3)`` uint8 frame and pump the window's events."""
        arr = _check_frame(frame)
        if self._disabled:
            return
        size = (int(arr.shape[1]), int(arr.shape[0]))
        if (self._screen is None or size != self._size) and not self._open(size):
            return
        pygame = self._pygame
        try:
            for event in pygame.event.get():
                if event.type == pygame.QUIT:
                    self.close()
                    self._disabled = True
                    return
            surface = pygame.image.frombuffer(np.ascontiguousarray(arr).tobytes(), size, "RGB")
            self._screen.blit(surface, (0, 0))
            pygame.display.flip()
        except Exception as exc:
            self.close()
            self._disable(f"pygame failed while drawing: {exc}")

    def close(self) -> None:
        """Close the window (safe to call any number of times)."""
        if self._screen is not None and self._pygame is not None:
            try:
                self._pygame.display.quit()
            except Exception:  # closing must never raise
                pass
        self._screen = None
        self._size = None

    def __enter__(self) -> HumanWindow:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass


# ---------------------------------------------------------------------- animations

_SUFFIXES = (".gif", ".png", ".mp4")


def _mp4_writer() -> Any:
    try:
        import imageio.v2 as iio
        import imageio_ffmpeg  # noqa: F401  (the ffmpeg backend imageio needs)
    except ImportError:
        raise ValueError(
            "writing .mp4 needs imageio with ffmpeg: pip install imageio imageio-ffmpeg "
            "(or save as .gif)"
        ) from None
    return iio


def save_animation(frames: list[np.ndarray], path: str | os.PathLike[str], fps: float = 10) -> Path:
    """Write ``frames`` (``(H, W, 3)`` uint8, all the same shape) to ``path``; returns it.

    ``.gif``: an animation looping forever at ``fps`` (consecutive identical frames are
    merged into one longer frame by Pillow); ``.png``: the last frame; ``.mp4``: only if
    imageio with ffmpeg is installed. The file is written to a temporary file in the same
    directory and then moved into place, so a reader never sees a partial file. Parent
    directories are created.
    """
    frames = list(frames)
    if not frames:
        raise ValueError("save_animation needs at least one frame, got an empty list")
    arrays = [_check_frame(f) for f in frames]
    shape = arrays[0].shape
    for k, a in enumerate(arrays):
        if a.shape != shape:
            raise ValueError(
                f"all frames must have the same shape; frame 0 is {shape}, frame {k} is {a.shape}"
            )
    number_above("fps", fps, 0)
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in _SUFFIXES:
        raise ValueError(f"path must end in one of {_SUFFIXES}, got {str(path)!r}")
    iio = _mp4_writer() if suffix == ".mp4" else None

    with atomic_path(path) as tmp:
        if suffix == ".gif":
            images = [Image.fromarray(np.ascontiguousarray(a)) for a in arrays]
            images[0].save(
                tmp,
                format="GIF",
                save_all=True,
                append_images=images[1:],
                duration=max(1, round(1000.0 / fps)),
                loop=0,
            )
        elif suffix == ".png":
            Image.fromarray(np.ascontiguousarray(arrays[-1])).save(tmp, format="PNG")
        else:
            with iio.get_writer(tmp, format="FFMPEG", mode="I", fps=fps) as writer:
                for a in arrays:
                    writer.append_data(a)
    return path

"""RGB frames of the warehouse, for eyes, GIFs, videos and torchrl's ``VideoRecorder``.

:func:`render_frame` draws the bare grid (``RMFSEnv.render``); :func:`render_annotated_frame`
adds what a viewer needs to follow a policy (AGV ids and colours, loaded or not, each AGV's
target, safety-filter overrides, a step / pods-returned counter and a legend), as used by
``sdqn-rollout``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from sdqn_torchrl._phases import PHASE_IDLE, PHASE_NAMES
from sdqn_torchrl.envs.layout import AISLE, POD, STATION, WALL, WarehouseLayout

__all__ = ["render_frame", "render_annotated_frame", "agv_colours", "write_gif", "write_mp4"]

_COLOURS = {
    AISLE: (236, 236, 236),
    POD: (222, 205, 180),  # an empty pod spot
    STATION: (90, 170, 90),
    WALL: (60, 60, 60),
}
_POD = (150, 100, 50)
_UNLOADED = (40, 90, 220)
_LOADED = (235, 140, 20)
_TARGET = (220, 30, 30)


def render_frame(
    layout: WarehouseLayout,
    position: torch.Tensor,
    target: torch.Tensor,
    loaded: torch.Tensor,
    pod_map: torch.Tensor,
    cell_pixels: int = 16,
) -> np.ndarray:
    """Draw one warehouse state.

    Cells: aisle light grey, wall dark grey, station green, empty pod spot beige, pod brown.
    AGVs are squares inside their cell, blue when unloaded and orange when loaded; each AGV's
    target is outlined in red.

    Args:
        layout: the warehouse.
        position / target: ``[A, 2]`` cells; ``loaded``: ``[A]`` or ``[A, 1]``; ``pod_map``: ``[H, W]``.
        cell_pixels: side of one cell in pixels.

    Returns:
        ``uint8`` array ``[H * cell_pixels, W * cell_pixels, 3]``.

    Examples:
        >>> from sdqn_torchrl.envs import RMFSEnv
        >>> env = RMFSEnv("paper", num_agvs=2, seed=0)
        >>> _ = env.reset()
        >>> env.render().shape
        (256, 256, 3)
    """
    px = int(cell_pixels)
    grid = layout.grid.cpu().numpy()
    pods = pod_map.cpu().numpy().astype(bool)
    base = np.zeros((*grid.shape, 3), dtype=np.uint8)
    for kind, colour in _COLOURS.items():
        base[grid == kind] = colour
    base[pods & (grid == POD)] = _POD
    img = np.repeat(np.repeat(base, px, axis=0), px, axis=1)
    img[::px, :, :] = (img[::px, :, :] * 0.85).astype(np.uint8)  # faint grid lines
    img[:, ::px, :] = (img[:, ::px, :] * 0.85).astype(np.uint8)
    margin = max(1, px // 5)
    for tr, tc in target.reshape(-1, 2).cpu().tolist():
        y, x = tr * px, tc * px
        img[y : y + px, x : x + 2] = _TARGET
        img[y : y + px, x + px - 2 : x + px] = _TARGET
        img[y : y + 2, x : x + px] = _TARGET
        img[y + px - 2 : y + px, x : x + px] = _TARGET
    for (r, c), is_loaded in zip(
        position.reshape(-1, 2).cpu().tolist(), loaded.reshape(-1).cpu().tolist()
    ):
        y, x = r * px + margin, c * px + margin
        img[y : y + px - 2 * margin, x : x + px - 2 * margin] = _LOADED if is_loaded else _UNLOADED
    return img


def write_gif(frames: Sequence[np.ndarray], path: str | Path, fps: int = 10) -> Path:
    """Write ``frames`` (``uint8 [H, W, 3]``) to an animated GIF with Pillow."""
    from PIL import Image

    if not frames:
        raise ValueError("write_gif needs at least one frame")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # one palette for the whole animation, taken from the first frame (every frame shows the
    # same cell, AGV and text colours): stable colours, and several times faster than letting
    # Pillow quantise each frame on its own
    first = Image.fromarray(np.asarray(frames[0], dtype=np.uint8)).quantize(colors=255)
    images = [first] + [
        Image.fromarray(np.asarray(f, dtype=np.uint8)).quantize(
            palette=first, dither=Image.Dither.NONE
        )
        for f in frames[1:]
    ]
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    return path


# tab10 without its brown and grey (they read as pods and aisles), then spread hues
_TAB10 = (
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (227, 119, 194),
    (188, 189, 34),
    (23, 190, 207),
    (20, 30, 140),
    (230, 190, 0),
)
_OVERRIDE = (230, 0, 0)
_PANEL = (250, 250, 250)
_TEXT = (20, 20, 20)


def agv_colours(num_agvs: int) -> list[tuple[int, int, int]]:
    """One distinct RGB colour per AGV (a tab10-like palette first, then spread hues)."""
    import colorsys

    colours = list(_TAB10[:num_agvs])
    for i in range(len(colours), num_agvs):
        r, g, b = colorsys.hsv_to_rgb((i * 0.618034) % 1.0, 0.75, 0.85)
        colours.append((int(255 * r), int(255 * g), int(255 * b)))
    return colours


def _font(size: int):
    from PIL import ImageFont

    try:  # Pillow >= 10.1 ships a scalable default font
        return ImageFont.load_default(size=size)
    except TypeError:  # older Pillow: the fixed bitmap font
        return ImageFont.load_default()


def render_annotated_frame(
    layout: WarehouseLayout,
    position: torch.Tensor,
    target: torch.Tensor,
    loaded: torch.Tensor,
    pod_map: torch.Tensor,
    *,
    phase: torch.Tensor | None = None,
    overrides: torch.Tensor | None = None,
    step: int = 0,
    pods_returned: int = 0,
    collisions: int = 0,
    override_count: int = 0,
    title: str = "",
    cell_pixels: int | None = None,
    min_size: int = 512,
) -> np.ndarray:
    """One warehouse state with AGV ids, targets, overrides, counters and a legend.

    The grid (left) uses the colours of :func:`render_frame`. Each AGV has its own colour
    (:func:`agv_colours`) and its id written on it: a disc when unloaded, a square with a
    brown pod inside when loaded; its target is outlined in the same colour and labelled with
    the id; an AGV whose move the safety filter replaced in the step that led to this state is
    crossed in red. The panel (right) shows ``title``, the step, pods returned, collisions and
    overrides so far, the legend, and one line per AGV (id, colour, loaded or not, leg).

    Args:
        layout: the warehouse.
        position / target: ``[A, 2]`` cells; ``loaded``: ``[A]`` or ``[A, 1]``; ``pod_map``:
            ``[H, W]``; ``phase``: ``[A]`` leg (0 to pod, 1 to station, 2 return, 3 idle).
        overrides: ``[A]`` bool, the AGVs whose action the safety filter replaced.
        step / pods_returned / collisions / override_count: the counters shown.
        title: first line of the panel (e.g. the policy).
        cell_pixels: pixels per cell (default: the smallest giving a grid of ``min_size`` px).
        min_size: smallest side of the grid in pixels when ``cell_pixels`` is not given.

    Returns:
        ``uint8`` array ``[max(H * px, panel height), W * px + panel width, 3]``.

    Examples:
        >>> from sdqn_torchrl.envs import RMFSEnv
        >>> env = RMFSEnv("paper", num_agvs=2, seed=0)
        >>> td = env.reset()
        >>> frame = render_annotated_frame(
        ...     env.layout, td["agents", "position"], td["agents", "target"],
        ...     td["agents", "loaded"], td["pod_map"], title="demo",
        ... )
        >>> frame.shape
        (512, 792, 3)
    """
    from PIL import Image, ImageDraw

    height, width = layout.shape
    px = int(cell_pixels) if cell_pixels else max(8, -(-int(min_size) // min(height, width)))
    grid = render_frame(layout, position, target.new_zeros((0, 2)), loaded, pod_map, px)
    agents = position.reshape(-1, 2).cpu().tolist()
    targets = target.reshape(-1, 2).cpu().tolist()
    is_loaded = loaded.reshape(-1).cpu().tolist()
    phases = phase.reshape(-1).cpu().tolist() if phase is not None else [None] * len(agents)
    crossed = (
        overrides.reshape(-1).cpu().tolist() if overrides is not None else [False] * len(agents)
    )
    colours = agv_colours(len(agents))
    small = _font(max(8, int(px * 0.45)))
    target_font = _font(max(8, int(px * 0.35)))
    line_h = 16
    font, bold = _font(13), _font(15)
    # wide enough for the title and the counter line (measured in the panel's bold font)
    longest = max(bold.getlength(title), bold.getlength("step 00000    pods returned 000/000"))
    panel_w = max(280, int(longest) + 24)
    listed = len(agents)
    header_lines = 13
    panel_h = (header_lines + listed) * line_h + 16
    grid_h = height * px
    if panel_h > max(grid_h, min_size):  # long fleets: list as many AGVs as fit
        listed = max(0, (max(grid_h, min_size) - 16) // line_h - header_lines - 1)
        panel_h = max(grid_h, min_size)
    frame_h = max(grid_h, panel_h)
    img = Image.new("RGB", (width * px + panel_w, frame_h), _PANEL)
    img.paste(Image.fromarray(grid), (0, 0))
    draw = ImageDraw.Draw(img)

    # the grid: station labels, targets, AGVs, overrides
    station = layout.grid.cpu().numpy() == STATION
    for r, c in zip(*np.nonzero(station)):
        draw.text(
            (c * px + px / 2, r * px + px / 2), "S", fill=(255, 255, 255), font=small, anchor="mm"
        )
    inset = max(1, px // 10)
    for i, (tr, tc) in enumerate(targets):
        if phases[i] == PHASE_IDLE:
            continue  # idle: the target is the AGV's own cell
        x, y = tc * px, tr * px
        draw.rectangle(
            [x + 1, y + 1, x + px - 2, y + px - 2], outline=colours[i], width=max(2, px // 10)
        )
        draw.text(
            (x + px - inset - 1, y + inset),
            str(i),
            fill=colours[i],
            font=target_font,
            anchor="rt",
            stroke_width=1,
            stroke_fill=(255, 255, 255),
        )
    margin = max(2, px // 6)
    for i, ((r, c), load) in enumerate(zip(agents, is_loaded)):
        box = [c * px + margin, r * px + margin, (c + 1) * px - margin, (r + 1) * px - margin]
        if load:
            draw.rectangle(box, fill=colours[i], outline=(0, 0, 0))
            pod = max(3, px // 4)
            draw.rectangle([box[0] + pod, box[1] + pod, box[2] - pod, box[3] - pod], fill=_POD)
        else:
            draw.ellipse(box, fill=colours[i], outline=(0, 0, 0))
        draw.text(
            ((box[0] + box[2]) / 2, (box[1] + box[3]) / 2),
            str(i),
            fill=(255, 255, 255),
            font=small,
            anchor="mm",
            stroke_width=1,
            stroke_fill=(0, 0, 0),
        )
        if crossed[i]:
            w = max(2, px // 8)
            draw.line([c * px, r * px, (c + 1) * px - 1, (r + 1) * px - 1], fill=_OVERRIDE, width=w)
            draw.line([(c + 1) * px - 1, r * px, c * px, (r + 1) * px - 1], fill=_OVERRIDE, width=w)

    # the panel: counters, legend, AGV list
    x0, y = width * px + 12, 8
    sw = 12  # swatch side

    def text(line: str, f=font, colour=_TEXT) -> None:
        nonlocal y
        draw.text((x0, y), line, fill=colour, font=f)
        y += line_h

    def swatch(kind: str, colour, label: str) -> None:
        nonlocal y
        box = [x0, y + 1, x0 + sw, y + 1 + sw]
        if kind == "disc":
            draw.ellipse(box, fill=colour, outline=(0, 0, 0))
        elif kind == "loaded":
            draw.rectangle(box, fill=colour, outline=(0, 0, 0))
            draw.rectangle([box[0] + 3, box[1] + 3, box[2] - 3, box[3] - 3], fill=_POD)
        elif kind == "outline":
            draw.rectangle(box, outline=colour, width=2)
        elif kind == "cross":
            draw.line(box, fill=colour, width=2)
            draw.line([box[2], box[1], box[0], box[3]], fill=colour, width=2)
        else:
            draw.rectangle(box, fill=colour, outline=(120, 120, 120))
        draw.text((x0 + sw + 8, y), label, fill=_TEXT, font=font)
        y += line_h

    if title:
        text(title, bold)
    text(f"step {step}    pods returned {pods_returned}/{layout.num_pods}", bold)
    text(f"collisions {collisions}    safety overrides {override_count}")
    y += 4
    swatch("cell", _POD, "pod on its storage spot")
    swatch("cell", _COLOURS[POD], "empty storage spot (pod away)")
    swatch("cell", _COLOURS[STATION], "picking station (S)")
    swatch("cell", _COLOURS[AISLE], "aisle")
    swatch("disc", (120, 120, 120), "AGV, unloaded (id on it)")
    swatch("loaded", (120, 120, 120), "AGV carrying a pod")
    swatch("outline", (120, 120, 120), "its target (same colour, id)")
    swatch("cross", _OVERRIDE, "move replaced by safety filter")
    y += 4
    for i in range(listed):
        leg = PHASE_NAMES[phases[i]] if phases[i] is not None else ""
        state = "loaded" if is_loaded[i] else "unloaded"
        swatch("loaded" if is_loaded[i] else "disc", colours[i], f"AGV {i}: {state}, {leg}")
    if listed < len(agents):
        text(f"... and {len(agents) - listed} more AGVs")
    return np.asarray(img, dtype=np.uint8)


def write_mp4(frames: Sequence[np.ndarray], path: str | Path, fps: int = 10) -> Path | None:
    """Write ``frames`` to an MP4 with imageio's ffmpeg plugin; ``None`` if it is not installed.

    The plugin is the optional ``imageio-ffmpeg`` package (``pip install "sdqn-torchrl[video]"``).
    Frames are padded to even sides (H.264 needs them).
    """
    try:
        import imageio.v2 as imageio
        import imageio_ffmpeg  # noqa: F401  (the plugin imageio uses for .mp4)
    except ImportError:
        return None
    if not frames:
        raise ValueError("write_mp4 needs at least one frame")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    h, w = frames[0].shape[:2]
    pad = ((0, h % 2), (0, w % 2), (0, 0))
    with imageio.get_writer(path, fps=fps, macro_block_size=1) as writer:
        for frame in frames:
            writer.append_data(np.pad(np.asarray(frame, dtype=np.uint8), pad, mode="edge"))
    return path

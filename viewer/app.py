"""``scale-render view``: the window, a thin adapter between moderngl-window's events and
:mod:`viewer.state`.

Each frame is painted by the same :class:`scale_render.render.FramePainter` as ``render`` (GL
rasteriser borrowed from the window's own context), shown as a texture with a text overlay.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import torch

from scale_render.motion.skeleton import SMPL_JOINTS
from viewer.state import HELP, MODE_KEYS, NEURAL_MAX_SIZE, ViewerOptions, ViewState, rotate_joint


def overlay(image: np.ndarray, lines: list[str]) -> np.ndarray:
    """Text lines over the top-left of an H×W×3 uint8 image (a dark band behind them)."""
    from PIL import Image, ImageDraw

    picture = Image.fromarray(image)
    draw = ImageDraw.Draw(picture)
    height = 14 * len(lines) + 6
    draw.rectangle((0, 0, picture.width, height), fill=(20, 20, 24))
    for i, line in enumerate(lines):
        draw.text((6, 3 + 14 * i), line, fill=(230, 230, 230))
    return np.asarray(picture)


def run_viewer(options: ViewerOptions) -> int:
    """Open the window (blocks until it is closed)."""
    import moderngl
    import moderngl_window as mglw

    from scale_render.motion import load_motion
    from scale_render.render import body_camera, grounded_clip, load_render_scale_run, to_uint8
    from scale_render.render_config import RenderConfig

    motion = load_motion(options.motion, fps=options.fps)
    # one painter for every mode: the models load once (before the window: a bad run is one
    # line, not a window that dies), each frame is posed once
    config = RenderConfig(
        motion=options.motion,
        out=None,
        frames_dir=".",
        outfit=options.outfit,
        scale_run=options.scale_run,
        renderer_run=options.renderer_run,
        modes=list(MODE_KEYS),
        size=options.size,
        fps=options.fps,
        neural_size=NEURAL_MAX_SIZE,
    )
    scale_run = load_render_scale_run(options.outfit, options.scale_run)
    trans, aims = grounded_clip(scale_run.body, motion.poses, motion.trans, options.fps)

    class Viewer(mglw.WindowConfig):
        gl_version = (3, 3)
        title = f"scale-render view — {Path(options.motion).name}"
        window_size = (options.size, options.size)
        aspect_ratio = None
        vsync = False
        resizable = False
        log_level = 30  # logging.WARNING: moderngl-window's INFO lines are not the user's business

        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            from scale_render.render import FramePainter
            from smplpix.raster_gl import GLPointRasteriser

            self.state = ViewState(mode=options.mode, num_frames=motion.num_frames)
            self.rasteriser = GLPointRasteriser(self.ctx)
            self.timings: dict[str, float] = {}
            self.painter = FramePainter(config, scale_run, self.rasteriser, self.timings)
            self.texture = self.ctx.texture((options.size, options.size), 3)
            self.texture.filter = (moderngl.LINEAR, moderngl.LINEAR)
            self.program = self.ctx.program(vertex_shader=QUAD_VERTEX, fragment_shader=QUAD_FRAGMENT)
            quad = np.array([-1, -1, 0, 1, 1, -1, 1, 1, -1, 1, 0, 0, 1, 1, 1, 0], dtype="f4")
            self.quad = self.ctx.vertex_array(
                self.program, [(self.ctx.buffer(quad.tobytes()), "2f 2f", "in_position", "in_uv")]
            )
            self.last_image: np.ndarray | None = None
            self.last_camera = None
            self.last_joints: torch.Tensor | None = None
            self.paint_ms = 0.0
            self.error: str | None = None  # the last paint's failure, shown on screen

        def camera(self, size: int):
            s = self.state
            index = int(s.frame) % motion.num_frames
            aim = aims[index].copy()
            camera = body_camera(aim, size, s.azimuth, s.elevation)
            # zoom and pan move the camera along its own axes
            camera.t = camera.t + torch.tensor([s.pan[0], s.pan[1], 0.0], dtype=torch.float32)
            camera.t[2] = camera.t[2] * s.zoom
            return camera

        def on_render(self, time_now: float, frame_time: float) -> None:
            s = self.state
            index = s.advance(frame_time, options.fps)
            painter = self.painter
            size = min(options.size, NEURAL_MAX_SIZE) if s.mode == "neural" else options.size
            camera = self.camera(size)
            pose = rotate_joint(motion.poses[index], s.pose_offsets)
            started = time.perf_counter()
            try:
                image = painter.paint(pose, trans[index], camera, [s.mode])[s.mode]
            except Exception as err:  # e.g. no shipped renderer: say so on screen, keep the window
                image = torch.zeros(size, size, 3)
                self.error = str(err)
            else:
                self.error = None
            self.paint_ms = 1000 * (time.perf_counter() - started)
            self.last_camera = camera
            self.last_joints = painter.last_joints
            frame = to_uint8(image)
            if size != options.size:
                from PIL import Image

                frame = np.asarray(Image.fromarray(frame).resize((options.size, options.size), Image.BILINEAR))
            frame = self.decorate(frame, index)
            self.last_image = frame
            self.ctx.screen.use()
            self.ctx.clear(0.0, 0.0, 0.0)
            self.texture.write(np.ascontiguousarray(frame).tobytes())
            self.texture.use(0)
            self.quad.render(moderngl.TRIANGLE_STRIP)

        def decorate(self, frame: np.ndarray, index: int) -> np.ndarray:
            s = self.state
            lines = [
                f"{s.mode}  frame {index}/{motion.num_frames}  x{s.speed:g}  {'playing' if s.playing else 'paused'}"
                f"  {self.paint_ms:.0f} ms  joint: {SMPL_JOINTS[s.joint].replace('_', ' ')}"
            ]
            if self.error:
                lines.append(f"error: {self.error}"[:110])
            if s.show_help:
                lines += list(HELP)
            return overlay(frame, lines)

        def on_key_event(self, key, action, modifiers) -> None:
            keys = self.wnd.keys
            if action != keys.ACTION_PRESS:
                return
            names = {
                keys.SPACE: "space",
                keys.LEFT: "left",
                keys.RIGHT: "right",
                keys.LEFT_BRACKET: "[",
                keys.RIGHT_BRACKET: "]",
                keys.NUMBER_1: "1",
                keys.NUMBER_2: "2",
                keys.NUMBER_3: "3",
                keys.NUMBER_4: "4",
                keys.NUMBER_5: "5",
            }
            names.update({getattr(keys, letter.upper()): letter for letter in "jkrhpqawsed"})
            if self.state.press(names.get(key, "")) == "screenshot":
                self.screenshot()

        def screenshot(self) -> None:
            from smplpix.runs import save_image

            if self.last_image is None:
                return
            folder = Path(options.screenshot_dir)
            existing = len(list(folder.glob("scale_render_view_*.png"))) if folder.exists() else 0
            path = folder / f"scale_render_view_{existing:03d}.png"
            image = self.last_image
            save_image(image, path)
            print(f"view: screenshot {path}", flush=True)

        def on_mouse_drag_event(self, x, y, dx, dy) -> None:
            self.state.drag(dx, dy, pan=bool(self.wnd.mouse_states.right))

        def on_mouse_scroll_event(self, x_offset, y_offset) -> None:
            self.state.scroll(y_offset)

        def on_mouse_press_event(self, x, y, button) -> None:
            if button != 1 or self.last_camera is None or self.last_joints is None:
                return
            scale = self.last_camera.width / options.size
            uv, depth = self.last_camera.project(self.last_joints)
            self.state.pick(uv.numpy(), depth.numpy(), (x * scale, y * scale), 25 * scale)

        def on_close(self) -> None:
            self.rasteriser.release()

    try:
        mglw.run_window_config(Viewer, args=["--window", options.window])
    except Exception as err:  # the window never opened (an unreachable DISPLAY, no GL 3.3 there)
        from scale_render.errors import InputError

        display = os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY") or "unset"
        reason = " ".join(str(err).split())[:200]
        raise InputError(
            f"DISPLAY={display}",
            f"cannot open a window ({type(err).__name__}: {reason}); start an X server there, "
            "or run it headless with xvfb-run -a scale-render view ...",
        ) from None
    return 0


QUAD_VERTEX = """
#version 330
in vec2 in_position;
in vec2 in_uv;
out vec2 uv;
void main() { gl_Position = vec4(in_position, 0.0, 1.0); uv = in_uv; }
"""
QUAD_FRAGMENT = """
#version 330
uniform sampler2D image;
in vec2 uv;
out vec4 color;
void main() { color = vec4(texture(image, uv).rgb, 1.0); }
"""

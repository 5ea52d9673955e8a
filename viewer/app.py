"""``scale-render view``: the window, a thin adapter between moderngl-window's events, the Dear
ImGui panels (:mod:`viewer.panels`) and :mod:`viewer.state`.

Each frame is painted by the same :class:`scale_render.render.FramePainter` as ``render`` (GL
rasteriser borrowed from the window's own context) with its SCALE step cached
(:mod:`viewer.painting`), shown as a texture left of the panel column. Screenshots and
recordings hold the picture as painted, without the panels.

With ``SCALE_RENDER_VIEW_TRACE=1`` in the environment the window also prints, for tests and
measurements, where its main controls lie (``view: widget NAME X0 Y0 X1 Y1``) and each painted
frame (``view: painted FRAME MODE MS ms cache hit|miss``).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from scale_render.motion.skeleton import SMPL_JOINTS
from smplpix.errors import UserError
from viewer.cache import FrameCache
from viewer.state import MODE_KEYS, NEURAL_MAX_SIZE, ViewerOptions, ViewState, next_free_path, rotate_joint

WINDOW_MIN_HEIGHT = 720
"""The window is at least this tall, so the panels fit beside a small picture."""
TRACE = os.environ.get("SCALE_RENDER_VIEW_TRACE") == "1"


@dataclass
class Clip:
    """A motion as the viewer plays it: poses F×24×3, grounded pelvis positions and camera aims F×3."""

    path: str
    poses: np.ndarray
    trans: np.ndarray
    aims: np.ndarray

    @property
    def num_frames(self) -> int:
        return len(self.poses)


def load_clip(path: str, body, fps: float) -> Clip:
    """Read a motion file (:func:`scale_render.motion.load_motion`, at ``fps``) with its feet on the floor."""
    from scale_render.motion import load_motion
    from scale_render.render import grounded_clip

    motion = load_motion(path, fps=fps)
    trans, aims = grounded_clip(body, motion.poses, motion.trans, fps)
    return Clip(str(path), motion.poses, trans, aims)


def stage_deltas(now: dict[str, float], before: dict[str, float]) -> dict[str, float]:
    """Milliseconds each stage took between two snapshots of accumulated seconds."""
    return {stage: 1000 * (seconds - before.get(stage, 0.0)) for stage, seconds in now.items()}


def run_viewer(options: ViewerOptions) -> int:
    """Open the window (blocks until it is closed)."""
    import moderngl
    import moderngl_window as mglw

    from scale_render.assets import MULTI_OUTFIT, shipped_multi_outfits, shipped_outfits
    from scale_render.render import load_render_scale_run
    from scale_render.render_config import DEFAULT_OUTFIT, RenderConfig
    from viewer.panels import PANEL_WIDTH, Panels, PanelStats

    # the clip and the models load before the window: a bad file or run is one line, not a
    # window that dies
    scale_run = load_render_scale_run(options.outfit, options.scale_run)
    first_clip = load_clip(options.motion, scale_run.body, options.fps)
    # one painter for every mode: each frame is posed once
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
    picture = options.size
    shipped_choices = tuple(shipped_outfits()) + ((MULTI_OUTFIT,) if shipped_multi_outfits() else ())

    def picture_sized(frame: np.ndarray) -> np.ndarray:
        """An H×W×3 uint8 frame scaled to the picture square (unchanged when it already is)."""
        if frame.shape[:2] == (picture, picture):
            return frame
        from PIL import Image

        return np.asarray(Image.fromarray(frame).resize((picture, picture), Image.BILINEAR))

    class Viewer(mglw.WindowConfig):
        gl_version = (3, 3)
        title = f"scale-render view — {Path(options.motion).name}"
        window_size = (picture + PANEL_WIDTH, max(picture, WINDOW_MIN_HEIGHT))
        aspect_ratio = None
        vsync = False
        resizable = False
        log_level = 30  # logging.WARNING: moderngl-window's INFO lines are not the user's business

        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            from imgui_bundle import imgui

            from smplpix.raster_gl import GLPointRasteriser
            from viewer.gui_renderer import GuiRenderer
            from viewer.painting import CachedPainter, LookAhead

            self.clip = first_clip
            self.state = ViewState(mode=options.mode, num_frames=self.clip.num_frames)
            self.take_run(scale_run)
            if options.scale_run is None:  # the combo shows the shipped model in use
                self.state.outfit = MULTI_OUTFIT if scale_run.outfits else options.outfit or DEFAULT_OUTFIT
            self.rasteriser = GLPointRasteriser(self.ctx)
            self.timings: dict[str, float] = {}
            self.cache = FrameCache(int(options.cache_mb * 2**20))
            self.painter = CachedPainter(config, scale_run, self.rasteriser, self.timings, self.cache)
            self.look_ahead = LookAhead(self.painter) if options.look_ahead > 0 else None
            self.texture = self.ctx.texture((picture, picture), 3)
            self.texture.filter = (moderngl.LINEAR, moderngl.LINEAR)
            self.program = self.ctx.program(vertex_shader=QUAD_VERTEX, fragment_shader=QUAD_FRAGMENT)
            quad = np.array([-1, -1, 0, 1, 1, -1, 1, 1, -1, 1, 0, 0, 1, 1, 1, 0], dtype="f4")
            self.quad = self.ctx.vertex_array(
                self.program, [(self.ctx.buffer(quad.tobytes()), "2f 2f", "in_position", "in_uv")]
            )
            imgui.create_context()
            imgui.get_io().set_ini_filename("")  # no imgui.ini left in the user's folder
            self.imgui = imgui
            self.gui = GuiRenderer(self.wnd)
            self.panels = Panels(
                motion_path=self.clip.path,
                renderer_path=options.renderer_run or "",
                outfit_choices=shipped_choices if options.scale_run is None else (),
            )
            self.stats = PanelStats(clip_name=Path(self.clip.path).name, cache_limit_mb=options.cache_mb)
            self.last_image: np.ndarray | None = None
            self.splat = None  # (points, colours, radius) of a splat mode, drawn by show_picture
            self.splat_camera = None
            self.splat_uploaded = False  # the rasteriser's buffers hold the splat: redraws upload nothing
            self.painted_view: tuple | None = None  # what last_image shows: repaint only on a change
            self.last_camera = None
            self.last_joints: torch.Tensor | None = None
            self.paint_ms = 0.0
            self.error: str | None = None  # the last paint's failure, shown on screen
            self.writer = None  # a VideoWriter while recording
            self.drag_orbits = False  # the drag began on the picture (not on a panel)
            self.printed_widgets: dict[str, tuple] = {}
            self.screenshot_wanted = False  # P was pressed: save the next painted picture

        # painting

        def camera(self, size: int):
            s = self.state
            from scale_render.render import body_camera

            camera = body_camera(self.clip.aims[s.aim_frame()].copy(), size, s.azimuth, s.elevation)
            # zoom and pan move the camera along its own axes
            camera.t = camera.t + torch.tensor([s.pan[0], s.pan[1], 0.0], dtype=torch.float32)
            camera.t[2] = camera.t[2] * s.zoom
            return camera

        def view_key(self, index: int) -> tuple:
            """Everything the picture depends on: an unchanged key needs no repaint."""
            s = self.state
            camera = (s.azimuth, s.elevation, s.zoom, *s.pan.tolist(), s.aim_frame())
            return (self.clip.path, index, s.mode, s.pose_edit_key(), s.look_key(), camera)

        def paint(self, index: int) -> None:
            """Paint frame ``index``: the points of a splat mode into :attr:`splat` (drawn by
            :meth:`show_picture` straight into the window), any other picture into
            :attr:`last_image` (picture × picture uint8, uploaded)."""
            from scale_render.render import to_uint8
            from scale_render.render_config import SPLAT_MODES

            s = self.state
            direct = options.draw_points and s.mode in SPLAT_MODES
            size = min(picture, s.neural_size) if s.mode == "neural" else picture
            camera = self.camera(size)
            self.painter.point_scale, self.painter.background, self.painter.neural_size = (
                s.point_scale,
                s.background,
                size,
            )
            if s.blend_outfits and s.blend_choice() != self.blended:
                self.blended = s.blend_choice()
                self.painter.scale_run = self.base_run.with_outfit(self.blended)
            pose = rotate_joint(self.clip.poses[index], s.pose_offsets)
            before, hits = dict(self.timings), self.cache.hits
            started = time.perf_counter()
            self.splat, self.last_image = None, None
            try:
                key = self.frame_key(index)
                if direct:
                    self.splat = self.painter.splat_frame(key, pose, self.clip.trans[index], camera, s.mode)
                    self.splat_camera, self.splat_uploaded = camera, False
                else:
                    image = self.painter.paint_frame(key, pose, self.clip.trans[index], camera, s.mode)
            except Exception as err:  # e.g. no shipped renderer: say so on screen, keep the window
                self.splat, image = None, torch.zeros(size, size, 3)
                self.error = " ".join(str(err).split())
            else:
                self.error = None
            self.paint_ms = 1000 * (time.perf_counter() - started)
            self.stats.stage_ms.update(stage_deltas(self.timings, before))
            self.last_camera = camera
            self.last_joints = self.painter.last_joints
            if self.splat is None:
                self.last_image = picture_sized(to_uint8(image))
            if TRACE:
                hit = "hit" if self.cache.hits > hits else "miss"
                print(f"view: painted {index} {s.mode} {self.paint_ms:.1f} ms cache {hit}", flush=True)

        def picture_viewport(self) -> tuple[int, int, int, int]:
            """The window's top-left square that shows the picture, in GL's pixels (y up)."""
            side = int(picture * self.wnd.pixel_ratio)
            return (0, self.wnd.buffer_size[1] - side, side, side)

        def shown_picture(self) -> np.ndarray:
            """What the picture square shows (picture × picture uint8): the painted image, or the
            drawn points read back from the window (only for a screenshot or a recording)."""
            if self.last_image is None:
                x, y, side, _ = self.picture_viewport()
                raw = self.ctx.screen.read(viewport=(x, y, side, side), components=3)
                frame = np.frombuffer(raw, np.uint8).reshape(side, side, 3)[::-1]
                self.last_image = np.ascontiguousarray(picture_sized(frame))
            return self.last_image

        def frame_key(self, index: int) -> tuple:
            """A frame's SCALE output in the cache: the clip (frames of another clip never match),
            the frame, the pose edit and the outfit (or blend) it is dressed in."""
            return (self.clip.path, index, self.state.pose_edit_key(), self.state.dress_key())

        def dress_ahead(self, index: int) -> None:
            """Ask the look-ahead thread for the frames after ``index`` in the loop range."""
            if self.look_ahead is None:
                return
            s = self.state
            frames = []
            for step in range(1, min(options.look_ahead, s.loop_length() - 1) + 1):
                ahead = int(s.wrap(index + step))
                pose = rotate_joint(self.clip.poses[ahead], s.pose_offsets)
                frames.append((self.frame_key(ahead), pose, self.clip.trans[ahead]))
            self.look_ahead.want(frames)

        def on_render(self, time_now: float, frame_time: float) -> None:
            s = self.state
            index = s.advance(frame_time, options.fps)
            view = self.view_key(index)
            if view != self.painted_view:
                self.paint(index)
                self.painted_view = view
                self.dress_ahead(index)
            started = time.perf_counter()
            self.show_picture()
            gui_started = self.time_stage("upload", started)
            # after the paint and before the panels: the picture shows what was asked before P
            if self.screenshot_wanted:
                self.screenshot_wanted = False
                self.screenshot()
            if self.writer is not None:
                self.writer.append(self.shown_picture())
                s.recorded_frame()
            self.draw_gui(frame_time)
            self.time_stage("gui", gui_started)

        def time_stage(self, stage: str, started: float) -> float:
            now = time.perf_counter()
            self.stats.stage_ms[stage] = 1000 * (now - started)
            return now

        def show_picture(self) -> None:
            """Draw the picture in the window's top-left square: the splat's points straight
            into the window, or the painted image as a texture."""
            self.ctx.screen.use()
            self.ctx.viewport = (0, 0, *self.wnd.buffer_size)
            self.ctx.clear(0.1, 0.1, 0.12)
            viewport = self.picture_viewport()
            if self.splat is not None:
                points, colors, radius = self.splat
                fresh = not self.splat_uploaded
                self.rasteriser.draw(
                    points if fresh else None,
                    colors if fresh else None,
                    self.splat_camera,
                    self.ctx.screen,
                    viewport,
                    background=self.state.background,
                    radius_m=radius,
                )
                self.splat_uploaded = True
                self.ctx.viewport = viewport
                return
            self.ctx.viewport = viewport
            self.texture.write(np.ascontiguousarray(self.last_image).tobytes())
            self.texture.use(0)
            self.quad.render(moderngl.TRIANGLE_STRIP)

        def draw_gui(self, frame_time: float) -> None:
            imgui = self.imgui
            io = imgui.get_io()
            io.delta_time = max(frame_time, 1e-4)
            io.display_size = self.wnd.size
            imgui.new_frame()
            self.stats.cache_frames = len(self.cache)
            self.stats.cache_mb = self.cache.used_bytes / 2**20
            self.stats.cache_hit_rate = self.cache.hit_rate()
            self.stats.paint_error = self.error
            actions = self.panels.draw(self.state, self.stats, picture, self.wnd.size[1])
            self.draw_status()
            imgui.render()
            self.gui.render(imgui.get_draw_data())
            for action in actions:
                self.act(*action)
            if TRACE:
                self.print_widgets()

        def draw_status(self) -> None:
            """The status line (and REC while recording) over the picture; not in screenshots."""
            imgui, s = self.imgui, self.state
            draw = imgui.get_foreground_draw_list()
            draw.push_clip_rect(imgui.ImVec2(0, 0), imgui.ImVec2(picture, picture))  # not over the panels
            line = (
                f"{s.mode}  frame {s.shown_frame()}/{self.clip.num_frames}  x{s.speed:g}  "
                f"{'playing' if s.playing else 'paused'}  {self.paint_ms:.0f} ms  "
                f"joint: {SMPL_JOINTS[s.joint].replace('_', ' ')}"
            )
            draw.add_rect_filled(imgui.ImVec2(0, 0), imgui.ImVec2(picture, 18), imgui.IM_COL32(20, 20, 24, 200))
            draw.add_text(imgui.ImVec2(5, 2), imgui.IM_COL32(230, 230, 230, 255), line)
            if s.recording:
                draw.add_circle_filled(imgui.ImVec2(picture - 52, 30), 6, imgui.IM_COL32(235, 40, 40, 255))
                draw.add_text(imgui.ImVec2(picture - 42, 23), imgui.IM_COL32(235, 40, 40, 255), "REC")
            if self.error:
                draw.add_text(imgui.ImVec2(5, 22), imgui.IM_COL32(255, 90, 90, 255), f"error: {self.error}"[:100])
            draw.pop_clip_rect()

        def print_widgets(self) -> None:
            for name, rect in self.panels.widgets.items():
                if self.printed_widgets.get(name) != rect:
                    self.printed_widgets[name] = rect
                    print(f"view: widget {name} {' '.join(map(str, rect))}", flush=True)

        # actions only the window can do

        def act(self, action: str, *args) -> None:
            if action == "screenshot":
                self.screenshot()
            elif action == "record":
                self.toggle_recording()
            elif action == "open":
                self.open_motion(args[0])
            elif action == "outfit":
                self.open_outfit(args[0])
            elif action == "renderer":
                self.open_renderer(args[0])

        def take_run(self, run) -> None:
            """Dress in ``run``: a multi-outfit run shows a weight slider per outfit, set to the
            blend it was loaded with (none: its first outfit)."""
            self.base_run = run  # a multi-outfit run before its blend
            self.state.use_blend(run.outfits)
            for i, weight in enumerate(run.outfit_weights or []):
                self.state.set_blend_weight(i, float(weight))
            self.blended = self.state.blend_choice() if run.outfits else None  # what painter.scale_run dresses in

        def open_outfit(self, name: str) -> None:
            """Dress in another shipped outfit (its own SCALE model), or in the multi-outfit
            model's first outfit, its blend sliders shown; frames already dressed in the old one
            stay cached under its name."""
            from scale_render.render import load_render_scale_run

            try:
                run = load_render_scale_run(*((None, name) if name == MULTI_OUTFIT else (name, None)))
            except Exception as err:  # shown in the panel: the window and the old outfit stay
                self.state.look_error = " ".join(str(err).split())
                return
            if self.look_ahead is not None:
                self.look_ahead.want([])
            self.take_run(run)
            self.painter.scale_run, self.painter.point_radius = run, None
            self.state.outfit, self.state.look_error = name, None
            print(f"view: outfit {name}", flush=True)

        def open_renderer(self, path: str) -> None:
            """Paint the neural mode with another renderer run ('': the shipped one)."""
            from dataclasses import replace

            from scale_render.render import load_render_network

            try:
                self.painter.network = load_render_network(replace(config, renderer_run=path or None))
            except Exception as err:
                self.state.look_error = " ".join(str(err).split())
                print(f"view: cannot load renderer {self.state.look_error}", flush=True)
                return
            self.state.look_error = None
            self.painted_view = None  # repaint with the new network
            print(f"view: renderer {path or 'shipped'}", flush=True)

        def screenshot(self) -> None:
            from smplpix.runs import save_image

            if self.last_image is None and self.splat is None:
                return
            folder = Path(options.screenshot_dir)
            folder.mkdir(parents=True, exist_ok=True)
            path = next_free_path(folder, "scale_render_view_", ".png")
            save_image(self.shown_picture(), path)
            self.stats.last_saved = str(path)
            print(f"view: screenshot {path} (frame {self.state.shown_frame()}, {self.state.mode})", flush=True)

        def toggle_recording(self) -> None:
            """Start a video of the picture, or finish the one being recorded."""
            from scale_render.render import VideoWriter

            s = self.state
            if self.writer is None:
                Path(options.screenshot_dir).mkdir(parents=True, exist_ok=True)
                path = s.start_recording(options.screenshot_dir)
                self.writer = VideoWriter(path, options.fps)
                print(f"view: recording {path}", flush=True)
                return
            writer, self.writer = self.writer, None
            path, frames = s.stop_recording()
            if frames:
                writer.close()
                self.stats.last_saved = str(path)
                print(f"view: recorded {path} ({frames} frames)", flush=True)
            else:  # nothing shown yet: an empty video is no video
                writer.abort()

        def open_motion(self, path: str) -> None:
            """Play another motion file; a bad one is reported in the panel and the clip stays."""
            path = str(Path(path.strip()).expanduser())
            try:
                clip = load_clip(path, scale_run.body, options.fps)
            except Exception as err:  # shown in the panel: a bad file never closes the window
                reason = str(err) if isinstance(err, UserError) else f"{path}: {type(err).__name__}: {err}"
                self.state.open_failed(reason)
                print(f"view: cannot open {' '.join(reason.split())}", flush=True)
                return
            self.clip = clip
            self.cache.clear()  # its keys are frames of the old clip
            if self.look_ahead is not None:
                self.look_ahead.want([])
            self.state.motion_opened(clip.num_frames)
            self.panels.motion_path = path
            self.stats.clip_name = Path(path).name
            self.wnd.title = f"scale-render view — {Path(path).name}"
            print(f"view: opened {path} ({clip.num_frames} frames)", flush=True)

        # events: ImGui sees every one; the viewer only those ImGui does not want

        def on_key_event(self, key, action, modifiers) -> None:
            self.gui.key_event(key, action, modifiers)
            keys = self.wnd.keys
            if action != keys.ACTION_PRESS or self.imgui.get_io().want_capture_keyboard:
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
                self.screenshot_wanted = True

        def on_unicode_char_entered(self, char: str) -> None:
            self.gui.unicode_char_entered(char)

        def on_picture(self, x: float, y: float) -> bool:
            """Whether (x, y) lies on the picture and no panel wants the mouse."""
            return x < picture and y < picture and not self.imgui.get_io().want_capture_mouse

        def on_mouse_position_event(self, x, y, dx, dy) -> None:
            self.gui.mouse_position_event(x, y, dx, dy)

        def on_mouse_drag_event(self, x, y, dx, dy) -> None:
            self.gui.mouse_drag_event(x, y, dx, dy)
            if self.drag_orbits:
                self.state.drag(dx, dy, pan=bool(self.wnd.mouse_states.right))

        def on_mouse_scroll_event(self, x_offset, y_offset) -> None:
            self.gui.mouse_scroll_event(x_offset, y_offset)
            if self.imgui.get_io().want_capture_mouse:
                return
            self.state.scroll(y_offset)

        def on_mouse_press_event(self, x, y, button) -> None:
            self.gui.mouse_press_event(x, y, button)
            self.drag_orbits = self.on_picture(x, y)
            if button != 1 or not self.drag_orbits or self.last_camera is None or self.last_joints is None:
                return
            scale = self.last_camera.width / picture
            uv, depth = self.last_camera.project(self.last_joints)
            self.state.pick(uv.numpy(), depth.numpy(), (x * scale, y * scale), 25 * scale)

        def on_mouse_release_event(self, x, y, button) -> None:
            self.gui.mouse_release_event(x, y, button)
            self.drag_orbits = False

        def on_files_dropped_event(self, x, y, paths) -> None:
            if paths:
                self.open_motion(str(paths[0]))

        def on_close(self) -> None:
            if self.look_ahead is not None:
                self.look_ahead.close()
            if self.writer is not None:
                self.toggle_recording()  # a window closed while recording keeps its video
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

"""The viewer's Dear ImGui panels: a column right of the picture.

Every control reads :class:`viewer.state.ViewState` and changes it only through its methods;
what only the window can do (save a screenshot, start or stop a video, open a file) comes back
from :meth:`Panels.draw` as an action.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from imgui_bundle import imgui

from scale_render.motion.skeleton import SMPL_JOINTS
from viewer.state import CAMERA_PRESETS, HELP, MODE_KEYS, NEURAL_SIZES, POINT_SCALES, ROTATION_LIMIT_DEGREES, ViewState

PANEL_WIDTH = 340
"""Width (pixels) of the panel column."""
RED = imgui.ImVec4(1.0, 0.25, 0.25, 1.0)
DIM = imgui.ImVec4(0.7, 0.7, 0.7, 1.0)


@dataclass
class PanelStats:
    """What the Stats and Motion panels show, measured by the window each frame."""

    clip_name: str = ""
    stage_ms: dict[str, float] = field(default_factory=dict)
    cache_frames: int = 0
    cache_mb: float = 0.0
    cache_limit_mb: float = 0.0
    cache_hit_rate: float = 0.0
    last_saved: str = ""
    paint_error: str | None = None


@dataclass
class Panels:
    """The panel column; ``motion_path`` is the text in the Motion panel's path field.

    ``widgets``: the last screen rectangle (x0, y0, x1, y1) of the named controls, for tests
    that click them.
    """

    motion_path: str = ""
    renderer_path: str = ""
    outfit_choices: tuple[str, ...] = ()
    widgets: dict[str, tuple[int, int, int, int]] = field(default_factory=dict)

    def draw(self, state: ViewState, stats: PanelStats, left: int, height: int) -> list[tuple]:
        """Lay the panels out in a column at x = ``left``; returns the window actions asked for:
        ``("screenshot",)``, ``("record",)`` (start or stop), ``("open", path)``, ``("outfit", name)``
        (a shipped single-outfit model), ``("renderer", path)``."""
        actions: list[tuple] = []
        imgui.set_next_window_pos(imgui.ImVec2(left, 0))
        imgui.set_next_window_size(imgui.ImVec2(PANEL_WIDTH, height))
        flags = imgui.WindowFlags_.no_move | imgui.WindowFlags_.no_resize | imgui.WindowFlags_.no_collapse
        imgui.begin("scale-render view", None, flags)
        self.playback(state)
        actions += self.look(state)
        self.pose(state)
        self.camera(state)
        actions += self.motion(state, stats)
        actions += self.output(state, stats)
        self.stats(stats)
        self.help(state)
        imgui.end()
        return actions

    def remember(self, name: str) -> None:
        """Note where the last drawn control lies on screen."""
        low, high = imgui.get_item_rect_min(), imgui.get_item_rect_max()
        self.widgets[name] = (int(low.x), int(low.y), int(high.x), int(high.y))

    def playback(self, state: ViewState) -> None:
        if not imgui.collapsing_header("Playback", imgui.TreeNodeFlags_.default_open):
            return
        if imgui.button("pause" if state.playing else "play", imgui.ImVec2(60, 0)):
            state.press("space")
        self.remember("play")
        imgui.same_line()
        if imgui.arrow_button("##back", imgui.Dir.left):
            state.step(-1)
        imgui.same_line()
        if imgui.arrow_button("##forward", imgui.Dir.right):
            state.step(1)
        imgui.same_line()
        imgui.text(f"frame {state.shown_frame()} / {state.num_frames}")
        last = max(0, state.num_frames - 1)
        changed, frame = imgui.slider_int("timeline", state.shown_frame(), 0, last)
        self.remember("timeline")
        if changed:
            state.scrub(frame)
        changed, speed = imgui.slider_float("speed", state.speed, 0.125, 8.0, "%.3gx", imgui.SliderFlags_.logarithmic)
        if changed:
            state.set_speed(speed)
        changed, loop = imgui.slider_int2("loop", [state.loop_start, state.loop_end], 0, last)
        if changed:
            state.set_loop(*loop)
        imgui.same_line()
        if imgui.small_button("all"):
            state.set_loop(0, last)

    def look(self, state: ViewState) -> list[tuple]:
        if not imgui.collapsing_header("Look", imgui.TreeNodeFlags_.default_open):
            return []
        actions = []
        changed, index = imgui.combo("mode", MODE_KEYS.index(state.mode), list(MODE_KEYS))
        self.remember("mode")
        if changed:
            state.set_mode(MODE_KEYS[index])
        if self.outfit_choices:  # shipped models; the multi-outfit one then shows its blend below
            current = self.outfit_choices.index(state.outfit) if state.outfit in self.outfit_choices else 0
            changed, index = imgui.combo("outfit", current, list(self.outfit_choices))
            self.remember("outfit")
            if changed and self.outfit_choices[index] != state.outfit:
                actions.append(("outfit", self.outfit_choices[index]))
        if state.blend_outfits:  # one model, several outfits: a weight each
            imgui.text("outfit blend")
            for i, name in enumerate(state.blend_outfits):
                changed, weight = imgui.slider_float(name, float(state.blend_weights[i]), 0.0, 1.0, "%.2f")
                self.remember(f"blend {name}")
                if changed:
                    state.set_blend_weight(i, weight)
        changed, scale = imgui.slider_float(
            "point size", state.point_scale, *POINT_SCALES, "%.2fx", imgui.SliderFlags_.logarithmic
        )
        self.remember("point size")
        if changed:
            state.set_point_scale(scale)
        changed, colour = imgui.color_edit3("background", list(state.background))
        if changed:
            state.set_background(colour)
        sizes = [str(size) for size in NEURAL_SIZES]
        changed, index = imgui.combo("neural size", NEURAL_SIZES.index(state.neural_size), sizes)
        if changed:
            state.set_neural_size(NEURAL_SIZES[index])
        imgui.set_next_item_width(-60)
        entered, self.renderer_path = imgui.input_text(
            "##renderer", self.renderer_path, imgui.InputTextFlags_.enter_returns_true
        )
        imgui.same_line()
        if imgui.button("load") or entered:
            actions.append(("renderer", self.renderer_path.strip()))
        imgui.text_colored(DIM, "renderer run folder (empty: the shipped one)")
        if state.look_error:
            imgui.push_style_color(imgui.Col_.text, RED)
            imgui.text_wrapped(state.look_error)
            imgui.pop_style_color()
        return actions

    def pose(self, state: ViewState) -> None:
        if not imgui.collapsing_header("Pose", imgui.TreeNodeFlags_.default_open):
            return
        if imgui.begin_list_box("##joints", imgui.ImVec2(-1, 110)):
            for index, name in enumerate(SMPL_JOINTS):
                edited = " *" if state.pose_offsets[index].any() else ""
                if imgui.selectable(f"{index:2d} {name.replace('_', ' ')}{edited}", index == state.joint)[0]:
                    state.select_joint(index)
            imgui.end_list_box()
        limit = ROTATION_LIMIT_DEGREES
        changed, degrees = imgui.slider_float3("x y z deg", state.joint_degrees(state.joint), -limit, limit, "%.0f")
        self.remember("rotation")
        if changed:
            state.set_joint_rotation(state.joint, degrees)
        if imgui.button("reset joint"):
            state.reset_joint(state.joint)
        imgui.same_line()
        if imgui.button("reset all"):
            state.reset_pose()

    def camera(self, state: ViewState) -> None:
        if not imgui.collapsing_header("Camera", imgui.TreeNodeFlags_.default_open):
            return
        for i, name in enumerate(CAMERA_PRESETS):
            if i:
                imgui.same_line()
            if imgui.button(name):
                state.camera_preset(name)
            self.remember(f"camera {name}")
        if imgui.checkbox("follow the pelvis", state.follow)[0]:
            state.toggle_follow()
        imgui.text_colored(DIM, "drag: orbit   right-drag: pan   wheel: zoom")

    def motion(self, state: ViewState, stats: PanelStats) -> list[tuple]:
        if not imgui.collapsing_header("Motion", imgui.TreeNodeFlags_.default_open):
            return []
        imgui.text_wrapped(f"playing {stats.clip_name}")
        imgui.set_next_item_width(-60)
        entered, self.motion_path = imgui.input_text(
            "##path", self.motion_path, imgui.InputTextFlags_.enter_returns_true
        )
        self.remember("path")
        imgui.same_line()
        opened = imgui.button("open")
        self.remember("open")
        imgui.text_colored(DIM, "or drop a .bvh/.npz/.pkl file on the window")
        if state.open_error:
            imgui.push_style_color(imgui.Col_.text, RED)
            imgui.text_wrapped(state.open_error)
            imgui.pop_style_color()
        return [("open", self.motion_path)] if (entered or opened) and self.motion_path.strip() else []

    def output(self, state: ViewState, stats: PanelStats) -> list[tuple]:
        if not imgui.collapsing_header("Output", imgui.TreeNodeFlags_.default_open):
            return []
        actions = []
        if imgui.button("screenshot (P)"):
            actions.append(("screenshot",))
        self.remember("screenshot")
        imgui.same_line()
        if imgui.button("stop recording" if state.recording else "record"):
            actions.append(("record",))
        self.remember("record")
        if state.recording:
            imgui.same_line()
            imgui.text_colored(RED, f"REC {state.recorded_frames}")
        if stats.last_saved:
            imgui.text_wrapped(f"saved {stats.last_saved}")
        return actions

    def stats(self, stats: PanelStats) -> None:
        if not imgui.collapsing_header("Stats", imgui.TreeNodeFlags_.default_open):
            return
        total = sum(stats.stage_ms.values())
        imgui.text(f"{total:6.1f} ms/frame ({1000 / total if total else 0:.1f} fps)")
        stages = list(stats.stage_ms.items())
        for row in (stages[:3], stages[3:]):
            imgui.text("  ".join(f"{stage} {ms:.1f}" for stage, ms in row))
        imgui.text(
            f"cache {stats.cache_frames} frames, {stats.cache_mb:.0f}/{stats.cache_limit_mb:.0f} MB, "
            f"hits {100 * stats.cache_hit_rate:.0f}%"
        )
        if stats.paint_error:
            imgui.push_style_color(imgui.Col_.text, RED)
            imgui.text_wrapped(stats.paint_error)
            imgui.pop_style_color()

    def help(self, state: ViewState) -> None:
        imgui.set_next_item_open(state.show_help)
        state.show_help = imgui.collapsing_header("Help (H)")
        if state.show_help:
            for line in HELP:
                imgui.text_wrapped(line)

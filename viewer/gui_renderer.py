"""Dear ImGui drawn with moderngl in a moderngl-window window.

moderngl-window 3.1.1's :class:`~moderngl_window.integrations.imgui_bundle.ModernglWindowRenderer`
predates Dear ImGui 1.92 (imgui-bundle ≥ 1.92): it asks for a font atlas bitmap that no longer
exists (``get_tex_data_as_rgba32``) and reads ``ImDrawCmd.texture_id``. This subclass keeps its
shaders, buffers and key map, and adds what 1.92 expects of a renderer: it creates, updates and
destroys the textures ImGui asks for (``RendererHasTextures``), draws with ``tex_ref``, and feeds
mouse input through the event API (``add_mouse_*_event``).
"""

from __future__ import annotations

import ctypes

import moderngl
import numpy as np
from imgui_bundle import imgui
from moderngl_window.integrations.imgui_bundle import ModernglWindowRenderer


class GuiRenderer(ModernglWindowRenderer):
    """ImGui for one moderngl-window window; call :meth:`render` after ``imgui.render()``."""

    MOUSE_BUTTONS = {1: 0, 2: 1, 3: 2}  # moderngl-window's left, right, middle → ImGui's 0, 1, 2

    def refresh_font_texture(self) -> None:
        # Called by the base class's constructor: with 1.92 ImGui creates its own textures
        # (the font atlas among them) on demand, uploaded in _update_textures.
        self.io.backend_flags |= imgui.BackendFlags_.renderer_has_textures
        platform = imgui.get_platform_io()
        largest = self.ctx.info["GL_MAX_TEXTURE_SIZE"]
        platform.renderer_texture_max_width = platform.renderer_texture_max_height = largest

    def _update_textures(self) -> None:
        for texture_data in imgui.get_platform_io().textures:
            status = texture_data.status
            if status == imgui.ImTextureStatus.want_create:
                pixels = texture_data.get_pixels_array()
                texture = self.ctx.texture((texture_data.width, texture_data.height), 4, data=pixels.tobytes())
                texture.filter = (moderngl.LINEAR, moderngl.LINEAR)
                texture.repeat_x = texture.repeat_y = False
                self.register_texture(texture)
                texture_data.set_tex_id(texture.glo)
                texture_data.status = imgui.ImTextureStatus.ok
            elif status == imgui.ImTextureStatus.want_updates:
                texture = self._textures[texture_data.tex_id]
                pixels = texture_data.get_pixels_array().reshape(texture_data.height, texture_data.width, 4)
                for rect in texture_data.updates:
                    block = np.ascontiguousarray(pixels[rect.y : rect.y + rect.h, rect.x : rect.x + rect.w])
                    texture.write(block.tobytes(), viewport=(rect.x, rect.y, rect.w, rect.h))
                texture_data.status = imgui.ImTextureStatus.ok
            elif status == imgui.ImTextureStatus.want_destroy and texture_data.tex_id in self._textures:
                texture = self._textures[texture_data.tex_id]
                self.remove_texture(texture)
                texture.release()
                texture_data.set_tex_id(0)
                texture_data.status = imgui.ImTextureStatus.destroyed

    def render(self, draw_data: imgui.ImDrawData) -> None:
        """Draw ImGui's draw lists over the whole window (the screen framebuffer)."""
        self._update_textures()
        io = self.io
        display_width, display_height = io.display_size
        fb_width = int(display_width * io.display_framebuffer_scale[0])
        fb_height = int(display_height * io.display_framebuffer_scale[1])
        if fb_width == 0 or fb_height == 0:
            return
        self.ctx.viewport = (0, 0, fb_width, fb_height)
        self.projMat.value = (
            *(2.0 / display_width, 0.0, 0.0, 0.0),
            *(0.0, -2.0 / display_height, 0.0, 0.0),
            *(0.0, 0.0, -1.0, 0.0),
            *(-1.0, 1.0, 0.0, 1.0),
        )
        draw_data.scale_clip_rects(imgui.ImVec2(*io.display_framebuffer_scale))
        self.ctx.enable_only(moderngl.BLEND)
        self.ctx.blend_equation = moderngl.FUNC_ADD
        self.ctx.blend_func = moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA
        for commands in draw_data.cmd_lists:
            vertex_bytes = commands.vtx_buffer.size() * imgui.VERTEX_SIZE
            index_bytes = commands.idx_buffer.size() * imgui.INDEX_SIZE
            for buffer, needed in ((self._vertex_buffer, vertex_bytes), (self._index_buffer, index_bytes)):
                if buffer.size < needed:  # a long panel: grow rather than overflow
                    buffer.orphan(2 * needed)
            self._vertex_buffer.write((ctypes.c_byte * vertex_bytes).from_address(commands.vtx_buffer.data_address()))
            self._index_buffer.write((ctypes.c_byte * index_bytes).from_address(commands.idx_buffer.data_address()))
            first = 0
            for command in commands.cmd_buffer:
                self._textures[command.tex_ref.get_tex_id()].use(0)
                x, y, z, w = command.clip_rect
                self.ctx.scissor = int(x), int(fb_height - w), int(z - x), int(w - y)
                self._vao.render(moderngl.TRIANGLES, vertices=command.elem_count, first=first)
                first += command.elem_count
        self.ctx.scissor = None
        self.ctx.disable(moderngl.BLEND)

    # input, through ImGui's event queue (1.87+)

    def mouse_position_event(self, x, y, dx, dy) -> None:
        self.io.add_mouse_pos_event(*self._mouse_pos_viewport(x, y))

    def mouse_drag_event(self, x, y, dx, dy) -> None:
        self.io.add_mouse_pos_event(*self._mouse_pos_viewport(x, y))

    def mouse_press_event(self, x, y, button) -> None:
        self.io.add_mouse_pos_event(*self._mouse_pos_viewport(x, y))
        if button in self.MOUSE_BUTTONS:
            self.io.add_mouse_button_event(self.MOUSE_BUTTONS[button], True)

    def mouse_release_event(self, x, y, button) -> None:
        self.io.add_mouse_pos_event(*self._mouse_pos_viewport(x, y))
        if button in self.MOUSE_BUTTONS:
            self.io.add_mouse_button_event(self.MOUSE_BUTTONS[button], False)

    def mouse_scroll_event(self, x_offset, y_offset) -> None:
        self.io.add_mouse_wheel_event(x_offset, y_offset)

    def key_event(self, key, action, modifiers) -> None:
        keys = self.wnd.keys
        if key in self.REVERSE_KEYMAP and action in (keys.ACTION_PRESS, keys.ACTION_RELEASE):
            self.io.add_key_event(self.REVERSE_KEYMAP[key], down=action == keys.ACTION_PRESS)

    def unicode_char_entered(self, char: str) -> None:
        self.io.add_input_character(ord(char))

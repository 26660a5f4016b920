"""The moderngl renderer: every box of the house drawn in one instanced call on an EGL context.

One unit cube (36 vertices with face normals) is drawn once per box; each instance carries its
centre, half extents, yaw, colour and instance id. A frame uploads the
instances inside the horizontal view wedge and costs
two uniform writes, one clear, one draw call and three pixel reads, which keeps the Python side
small enough for the simulator to step at hundreds of frames per second on Mesa's llvmpipe.

The framebuffer has three colour attachments, written by the fragment shader in one pass:
  0. RGBA8 shaded colour,
  1. R32I instance id + 1 (so the cleared value 0 means "nothing hit"),
  2. R32F z-depth along the optical axis (0 where nothing was hit),
plus a depth buffer for hidden-surface removal.

The projection flips y, so GL's bottom-up rows come back in image order (row 0 at the top) with
no copy; the flip mirrors the triangle winding, hence `front_face = "cw"` for back-face culling.
Camera, clipping and shading conventions are those of `navmem.sim.renderer`.
"""

from __future__ import annotations

import numpy as np

from navmem.scene.house import House
from navmem.sim.base import AgentState, SimConfig
from navmem.sim.camera import (
    AMBIENT,
    DIFFUSE,
    LIGHT_DIR,
    NEAR,
    Camera,
    ConeCuller,
    Frame,
    RendererUnavailableError,
    egl_context,
    house_boxes,
    scene_far,
)

_VERTEX_SHADER = """
#version 330
in vec3 in_pos;      // unit cube corner in [-1, 1]^3
in vec3 in_normal;   // outward face normal of the cube
in vec3 in_center;   // per instance
in vec3 in_half;
in vec2 in_yaw_cs;   // (cos yaw, sin yaw)
in vec3 in_color;
in int in_id;

uniform vec3 eye;        // camera position in the world
uniform vec2 head_cs;    // (cos heading, sin heading)
uniform vec2 inv_tan;    // (1 / tan(hfov / 2), 1 / tan(vfov / 2))
uniform vec2 depth_ab;   // clip.z = a * zdepth + b for the near / far planes
uniform vec3 light_dir;
uniform vec2 lambert;    // (ambient, diffuse)

flat out vec3 v_color;
flat out int v_id;
out float v_zdepth;

vec3 yaw_rotate(vec3 v, vec2 cs) {
    // rotation about +y, counter-clockwise seen from above (the heading's sense)
    return vec3(cs.x * v.x + cs.y * v.z, v.y, -cs.y * v.x + cs.x * v.z);
}

void main() {
    vec3 world = in_center + yaw_rotate(in_pos * in_half, in_yaw_cs);
    vec3 normal = yaw_rotate(in_normal, in_yaw_cs);
    vec3 rel = world - eye;
    vec3 right = vec3(head_cs.x, 0.0, -head_cs.y);
    vec3 forward = vec3(-head_cs.y, 0.0, -head_cs.x);
    float xc = dot(rel, right);
    float zd = dot(rel, forward);
    // y is negated so that the framebuffer's first row is the image's top row
    gl_Position = vec4(xc * inv_tan.x, -rel.y * inv_tan.y, depth_ab.x * zd + depth_ab.y, zd);
    v_color = in_color * (lambert.x + lambert.y * max(0.0, dot(normal, light_dir)));
    v_id = in_id + 1;
    v_zdepth = zd;
}
"""

_FRAGMENT_SHADER = """
#version 330
flat in vec3 v_color;
flat in int v_id;
in float v_zdepth;
layout(location = 0) out vec4 out_color;
layout(location = 1) out int out_id;
layout(location = 2) out float out_depth;
void main() {
    out_color = vec4(v_color, 1.0);
    out_id = v_id;
    out_depth = v_zdepth;
}
"""


def _cube_mesh() -> np.ndarray:
    """36 vertices (position, outward normal) of the cube [-1, 1]^3, counter-clockwise from outside."""
    rows: list[list[float]] = []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            normal = np.zeros(3)
            normal[axis] = sign
            # two in-face axes ordered so that u x v = normal (counter-clockwise seen from outside)
            u = np.zeros(3)
            v = np.zeros(3)
            u[(axis + 1) % 3] = 1.0
            v[(axis + 2) % 3] = 1.0
            if sign < 0:
                u, v = v, u
            corners = [normal - u - v, normal + u - v, normal + u + v, normal - u + v]
            for k in (0, 1, 2, 0, 2, 3):
                rows.append([*corners[k], *normal])
    return np.array(rows, dtype=np.float32)


class GLRenderer:
    """moderngl/EGL renderer of a house (see the module docstring)."""

    def __init__(self, house: House, config: SimConfig) -> None:
        """Create the EGL context and upload the house; RendererUnavailableError if EGL fails."""
        self.camera = cam = Camera.from_config(config)
        self._ctx = egl_context(cam)
        import moderngl  # importable: egl_context checked
        self._closed = False
        self.device: str = "unknown"  # the GL_RENDERER string, for benchmark reports
        try:
            with self._ctx:
                self._setup(house, config)
                self.device = str(self._ctx.info.get("GL_RENDERER", "unknown"))
        except Exception as exc:
            self._closed = True
            self._ctx.release()
            if isinstance(exc, moderngl.Error):  # e.g. a driver below GL 3.3 rejects the shaders
                raise RendererUnavailableError(f"OpenGL setup failed on this driver ({exc})") from exc
            raise

    def _setup(self, house: House, config: SimConfig) -> None:
        import moderngl

        ctx = self._ctx
        cam = self.camera
        w, h = cam.width, cam.height
        self._prog = ctx.program(vertex_shader=_VERTEX_SHADER, fragment_shader=_FRAGMENT_SHADER)
        boxes = house_boxes(house)
        instances = np.zeros(
            boxes.count,
            dtype=[("c", "<f4", 3), ("h", "<f4", 3), ("cs", "<f4", 2), ("col", "<f4", 3), ("id", "<i4")],
        )
        instances["c"] = boxes.center
        instances["h"] = boxes.half
        instances["cs"] = np.stack([np.cos(boxes.yaw), np.sin(boxes.yaw)], axis=1)
        instances["col"] = boxes.color
        instances["id"] = boxes.instance_id
        self._instances = instances
        self._culler = ConeCuller(boxes, cam)
        self._vbo = ctx.buffer(_cube_mesh().tobytes())
        # a zero-length buffer is an error in GL; an empty house draws nothing anyway
        self._ibo = ctx.buffer(reserve=max(1, boxes.count) * instances.dtype.itemsize, dynamic=True)
        self._vao = ctx.vertex_array(
            self._prog,
            [
                (self._vbo, "3f 3f", "in_pos", "in_normal"),
                (self._ibo, "3f 3f 2f 3f 1i /i", "in_center", "in_half", "in_yaw_cs", "in_color", "in_id"),
            ],
        )
        far = scene_far(house, config)
        self._prog["inv_tan"].value = (1.0 / cam.tan_half_hfov, 1.0 / cam.tan_half_vfov)
        self._prog["depth_ab"].value = ((far + NEAR) / (far - NEAR), -2.0 * far * NEAR / (far - NEAR))
        self._prog["light_dir"].value = tuple(float(x) for x in LIGHT_DIR)
        self._prog["lambert"].value = (AMBIENT, DIFFUSE)
        self._eye = self._prog["eye"]
        self._head = self._prog["head_cs"]
        self._color_rb = ctx.renderbuffer((w, h), 4, dtype="f1")
        self._id_rb = ctx.renderbuffer((w, h), 1, dtype="i4")
        self._depth_rb = ctx.renderbuffer((w, h), 1, dtype="f4")
        self._zbuf = ctx.depth_renderbuffer((w, h))
        self._fbo = ctx.framebuffer(
            color_attachments=[self._color_rb, self._id_rb, self._depth_rb], depth_attachment=self._zbuf
        )
        ctx.enable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
        ctx.front_face = "cw"  # the y flip in the projection mirrors the winding
        self._fbo.use()
        self._fbo.viewport = (0, 0, w, h)
        self._id_raw = np.empty((h, w), dtype=np.int32)
        self._max_depth = np.float32(cam.max_depth)

    def render(self, state: AgentState) -> Frame:
        """(rgb, depth, semantic) for the agent state; arrays are fresh (safe to keep)."""
        if self._closed:
            raise RuntimeError("GLRenderer.render called after close()")
        cam = self.camera
        h = float(state.heading)
        x, y, z = state.position
        rgb = np.empty((cam.height, cam.width, 3), dtype=np.uint8)
        depth = np.empty((cam.height, cam.width), dtype=np.float32)
        # Several renderers may live in one process, and GL calls go to whichever context is
        # current: make ours current for the frame (~3 us) and restore the caller's afterwards.
        with self._ctx:
            self._eye.value = (float(x), float(y) + cam.height_m, float(z))
            self._head.value = (np.cos(h), np.sin(h))
            self._fbo.use()
            self._fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
            # Only boxes in the horizontal view wedge are drawn (~25% faster at 128 px); the upload
            # is a few kB. They keep the house's order, not nearest-first: sorting gained nothing
            # measurable and, with depth test LESS, the first-drawn of two coplanar faces wins,
            # the ray caster's tie-break too (lower box index), so the renderers agree more often.
            idx, _ = self._culler.visible(state)
            if idx.size:
                self._ibo.write(self._instances[idx])
                self._vao.render(instances=int(idx.size))
            self._fbo.read_into(rgb, components=3, attachment=0, dtype="f1")
            self._fbo.read_into(self._id_raw, components=1, attachment=1, dtype="i4")
            self._fbo.read_into(depth, components=1, attachment=2, dtype="f4")
        semantic = self._id_raw - 1
        # cleared pixels read 0 (no hit); far ones clip at max_depth: both become max_depth
        depth[depth <= 0.0] = self._max_depth
        np.minimum(depth, self._max_depth, out=depth)
        return rgb, depth, semantic

    def close(self) -> None:
        """Release the GL objects and the context (idempotent)."""
        if self._closed:
            return
        self._closed = True
        with self._ctx:
            for obj in (self._fbo, self._color_rb, self._id_rb, self._depth_rb, self._zbuf, self._vao, self._vbo,
                        self._ibo, self._prog):
                obj.release()
        self._ctx.release()

    def __del__(self) -> None:
        # contexts are a process-wide resource under EGL; free them even if close() was forgotten
        try:
            if not getattr(self, "_closed", True):
                self.close()
        except Exception:
            pass

"""The moderngl renderer of triangle meshes (glTF/GLB scenes), with the box renderer's camera and outputs.

Same conventions as `navmem.sim.render_gl` (camera, y flip, Lambert shading under the fixed light, three
colour attachments: RGBA8 colour, R32I instance id + 1, R32F z-depth): only the geometry differs. The
scene's triangles are uploaded once, grouped by texture; each group is one draw call with its
base-colour texture bound (a white 1x1 texture for untextured ones), the colour being texture x base
colour factor. Instance ids are the scene's per-node ids (`MeshScene.instance`), or, given a semantic
mesh (`navmem.scene.semantics`), its object ids: that mesh is drawn in a first pass whose id buffer is
kept, as habitat draws its semantic mesh for the semantic sensor. Faces are drawn from both sides
(meshes are not always closed), with each face's normal turned towards the camera.
"""

from __future__ import annotations

import numpy as np

from navmem.scene.mesh import MeshScene
from navmem.sim.base import AgentState, SimConfig
from navmem.sim.camera import AMBIENT, DIFFUSE, LIGHT_DIR, NEAR, Camera, Frame, egl_context

_VERTEX_SHADER = """
#version 330
in vec3 in_pos;
in vec3 in_normal;
in vec2 in_uv;
in vec3 in_color;
in int in_id;
uniform vec3 eye;
uniform vec2 head_cs;
uniform vec2 inv_tan;
uniform vec2 depth_ab;
out vec3 v_normal;
out vec3 v_rel;
out vec2 v_uv;
flat out vec3 v_color;
flat out int v_id;
out float v_zdepth;
void main() {
    vec3 rel = in_pos - eye;
    vec3 right = vec3(head_cs.x, 0.0, -head_cs.y);
    vec3 forward = vec3(-head_cs.y, 0.0, -head_cs.x);
    float zd = dot(rel, forward);
    gl_Position = vec4(dot(rel, right) * inv_tan.x, -rel.y * inv_tan.y, depth_ab.x * zd + depth_ab.y, zd);
    v_normal = in_normal;
    v_rel = rel;
    v_uv = in_uv;
    v_color = in_color;
    v_id = in_id + 1;
    v_zdepth = zd;
}
"""

_FRAGMENT_SHADER = """
#version 330
in vec3 v_normal;
in vec3 v_rel;
in vec2 v_uv;
flat in vec3 v_color;
flat in int v_id;
in float v_zdepth;
uniform sampler2D base_color;
uniform vec3 light_dir;
uniform vec2 lambert;
layout(location = 0) out vec4 out_color;
layout(location = 1) out int out_id;
layout(location = 2) out float out_depth;
void main() {
    vec3 n = dot(v_normal, v_rel) > 0.0 ? -v_normal : v_normal;  // the side facing the camera
    vec3 albedo = texture(base_color, v_uv).rgb * v_color;
    out_color = vec4(albedo * (lambert.x + lambert.y * max(0.0, dot(n, light_dir))), 1.0);
    out_id = v_id;
    out_depth = v_zdepth;
}
"""


def vertex_records(scene: MeshScene, select: np.ndarray) -> np.ndarray:
    """Interleaved vertices (pos, normal, uv, colour, id) of the selected triangles."""
    n = int(select.sum())
    rec = np.zeros((n, 3), dtype=[("p", "<f4", 3), ("n", "<f4", 3), ("uv", "<f4", 2), ("c", "<f4", 3), ("id", "<i4")])
    rec["p"] = scene.triangles[select]
    rec["n"] = scene.normals[select][:, None, :]
    rec["uv"] = scene.uvs[select]
    rec["c"] = scene.colors[select][:, None, :]
    rec["id"] = scene.instance[select][:, None]
    return rec.reshape(-1)


class MeshRenderer:
    """moderngl/EGL renderer of a `MeshScene` (module doc)."""

    def __init__(self, scene: MeshScene, config: SimConfig, semantic: MeshScene | None = None) -> None:
        """Create the EGL context and upload the scene (and its semantic mesh, whose ids the semantic
        output then shows); RendererUnavailableError if EGL fails."""
        self.camera = cam = Camera.from_config(config)
        self._ctx = egl_context(cam)
        self._closed = False
        with self._ctx:
            self._setup(scene, config)
            self._semantic_groups = self._upload(semantic, textured=False) if semantic is not None else []

    def _setup(self, scene: MeshScene, config: SimConfig) -> None:
        import moderngl

        ctx, cam = self._ctx, self.camera
        self._prog = ctx.program(vertex_shader=_VERTEX_SHADER, fragment_shader=_FRAGMENT_SHADER)
        lo, hi = scene.bounds
        far = float(min(config.max_depth * 2.0, np.linalg.norm(hi - lo) + 1.0))
        self._prog["inv_tan"].value = (1.0 / cam.tan_half_hfov, 1.0 / cam.tan_half_vfov)
        self._prog["depth_ab"].value = ((far + NEAR) / (far - NEAR), -2.0 * far * NEAR / (far - NEAR))
        self._prog["light_dir"].value = tuple(float(x) for x in LIGHT_DIR)
        self._prog["lambert"].value = (AMBIENT, DIFFUSE)
        self._white = ctx.texture((1, 1), 3, bytes([255, 255, 255]))
        self._groups = self._upload(scene)
        w, h = cam.width, cam.height
        self._color_rb = ctx.renderbuffer((w, h), 4, dtype="f1")
        self._id_rb = ctx.renderbuffer((w, h), 1, dtype="i4")
        self._depth_rb = ctx.renderbuffer((w, h), 1, dtype="f4")
        self._zbuf = ctx.depth_renderbuffer((w, h))
        self._fbo = ctx.framebuffer(color_attachments=[self._color_rb, self._id_rb, self._depth_rb],
                                    depth_attachment=self._zbuf)
        ctx.enable(moderngl.DEPTH_TEST)
        self._fbo.viewport = (0, 0, w, h)
        self._id_raw = np.empty((h, w), dtype=np.int32)

    def _upload(self, scene: MeshScene, textured: bool = True) -> list:
        """One (vbo, vao, texture) draw group per texture of `scene`; untextured, one group of every face
        (the semantic pass keeps only the id buffer, so its code-colour textures need not reach the GPU)."""
        ctx, groups = self._ctx, []
        materials = scene.material if textured else np.full(len(scene.material), -1)
        for material in np.unique(materials):
            records = vertex_records(scene, materials == material)
            vbo = ctx.buffer(records.tobytes())
            vao = ctx.vertex_array(self._prog, [(vbo, "3f 3f 2f 3f 1i", "in_pos", "in_normal", "in_uv", "in_color",
                                                 "in_id")])
            texture = self._white
            if material >= 0:
                image = np.ascontiguousarray(scene.textures[int(material)][::-1])  # GL's rows run bottom-up
                texture = ctx.texture((image.shape[1], image.shape[0]), 3, image.tobytes())
                texture.build_mipmaps()
                texture.repeat_x = texture.repeat_y = True
            groups.append((vbo, vao, texture))
        return groups

    def _draw(self, groups: list) -> None:
        self._fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        for _, vao, texture in groups:
            texture.use(0)
            vao.render()

    def render(self, state: AgentState) -> Frame:
        """(rgb, depth, semantic) for the agent state; fresh arrays."""
        if self._closed:
            raise RuntimeError("MeshRenderer.render called after close()")
        cam = self.camera
        rgb = np.empty((cam.height, cam.width, 3), dtype=np.uint8)
        depth = np.empty((cam.height, cam.width), dtype=np.float32)
        x, y, z = state.position
        with self._ctx:
            self._prog["eye"].value = (float(x), float(y) + cam.height_m, float(z))
            self._prog["head_cs"].value = (float(np.cos(state.heading)), float(np.sin(state.heading)))
            self._fbo.use()
            if self._semantic_groups:
                self._draw(self._semantic_groups)
                self._fbo.read_into(self._id_raw, components=1, attachment=1, dtype="i4")
            self._draw(self._groups)
            self._fbo.read_into(rgb, components=3, attachment=0, dtype="f1")
            if not self._semantic_groups:
                self._fbo.read_into(self._id_raw, components=1, attachment=1, dtype="i4")
            self._fbo.read_into(depth, components=1, attachment=2, dtype="f4")
        depth[depth <= 0.0] = cam.max_depth
        np.minimum(depth, np.float32(cam.max_depth), out=depth)
        return rgb, depth, self._id_raw - 1

    def close(self) -> None:
        """Release the GL objects and the context (idempotent)."""
        if self._closed:
            return
        self._closed = True
        with self._ctx:
            for vbo, vao, texture in self._groups + self._semantic_groups:
                vao.release()
                vbo.release()
                if texture is not self._white:
                    texture.release()
            for obj in (self._white, self._fbo, self._color_rb, self._id_rb, self._depth_rb, self._zbuf, self._prog):
                obj.release()
        self._ctx.release()

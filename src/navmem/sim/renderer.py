"""The renderer contract and the renderer factory.

A renderer turns an `AgentState` into three aligned images: RGB (H, W, 3) uint8, depth (H, W)
float32 and semantic instance ids (H, W) int32. Two implementations compute the same image:

- `render_gl.GLRenderer`: moderngl on an EGL context (Mesa llvmpipe on a CPU, the GPU where present);
- `render_numpy.NumpyRenderer`: a vectorised ray caster, the fallback and the test reference.

The camera and the shading both use live in `navmem.sim.camera`; this module imports the two
renderers only inside `make_renderer`, and neither imports it, so there is no import cycle.

Depth is z-depth along the optical axis in metres (as Habitat's depth sensor), clipped at
`max_depth`. Where a ray hits nothing, depth reads `max_depth`, semantic -1 and RGB black. Hits
beyond `max_depth` still report their instance id and colour, as Habitat's semantic sensor does:
only the depth channel is clipped. Surfaces closer than `NEAR` along the axis are clipped away, and
only faces turned towards the camera are drawn (a camera inside a box does not see that box).
"""

from __future__ import annotations

import warnings
from typing import Protocol

from navmem.errors import NavmemError
from navmem.scene.house import House
from navmem.sim.base import AgentState, SimConfig
from navmem.sim.camera import Frame, RendererUnavailableError

RENDERER_NAMES = ("auto", "gl", "numpy")


class Renderer(Protocol):
    """Draws the house from an agent state."""

    def render(self, state: AgentState) -> Frame:
        """(rgb (H, W, 3) uint8, depth (H, W) float32 metres, semantic (H, W) int32 ids, -1 = nothing)."""
        ...

    def close(self) -> None:
        """Release resources (a GL context); rendering after close is an error."""
        ...


_fallback_warned = False


def make_renderer(house: House, config: SimConfig) -> Renderer:
    """The renderer `config.renderer` names: "gl", "numpy", or "auto" (GL, else numpy with one warning).

    "gl" raises `RendererUnavailableError` when no EGL context can be made; "auto" then falls back
    to the numpy ray caster and warns once per process, so long runs do not repeat it per episode.
    """
    global _fallback_warned
    name = config.renderer
    if name not in RENDERER_NAMES:
        raise NavmemError(f"renderer {name!r} is not one of {', '.join(RENDERER_NAMES)}")
    if name in ("gl", "auto"):
        try:
            from navmem.sim.render_gl import GLRenderer

            return GLRenderer(house, config)
        except (RendererUnavailableError, ImportError) as exc:
            if name == "gl":
                if isinstance(exc, RendererUnavailableError):
                    raise
                raise RendererUnavailableError(f"GL renderer unavailable: {exc}") from exc
            if not _fallback_warned:
                _fallback_warned = True
                warnings.warn(
                    f"navmem: GL renderer unavailable ({exc}); using the slower numpy ray caster",
                    RuntimeWarning,
                    stacklevel=2,
                )
    from navmem.sim.render_numpy import NumpyRenderer

    return NumpyRenderer(house, config)

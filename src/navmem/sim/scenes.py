"""One simulator for every kind of scene an episode file may name: house seeds, floor plans, mesh files.

An episode's ``scene_id`` says where its scene comes from:

- ``house_00042``: a generated house of the embedded simulator (`navmem.sim.embedded`);
- ``PATH.glb`` / ``PATH.gltf`` / ``PATH.stage_config.json``: a mesh scene, walked on its lowest
  floor and drawn by the mesh renderer (`FloorPlanSimulator.from_mesh`);
- ``PATH.npy#cell=M``: a top-down occupancy map (habitat's ``*_topdown_binary.npy``) at M metres a
  cell, no images (`FloorPlanSimulator.from_map`); the cell size is part of the id because the
  array alone does not carry it.

`SceneRouter` implements the `Simulator` protocol by handing every call to the simulator of the
scene loaded last (each scene file is read once and kept), so `navmem eval` plays episodes on real
floor plans and GLB scenes as it does on houses. Relative paths resolve from the working directory.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from navmem.errors import NavmemError
from navmem.sim.base import SimConfig

MESH_SUFFIXES = (".glb", ".gltf", ".stage_config.json")
CELL_TAG = "#cell="


def floor_plan_scene_id(path: str | Path, cell_size: float) -> str:
    """The scene id of an occupancy map: its path and cell size (module doc)."""
    return f"{path}{CELL_TAG}{cell_size:g}"


def scene_file(scene_id: str) -> tuple[Path, float | None] | None:
    """(path, cell size or None) when `scene_id` names a scene file, None for a house id; NavmemError if malformed."""
    base, _, cell = scene_id.partition(CELL_TAG)
    if base.endswith(".npy"):
        try:
            size = float(cell)
        except ValueError:
            raise NavmemError(f"scene {scene_id!r}: an occupancy map's id needs its cell size, e.g. "
                              f"{base}{CELL_TAG}0.1") from None
        if not 0 < size <= 10:
            raise NavmemError(f"scene {scene_id!r}: the cell size must lie in (0, 10] metres")
        return Path(base), size
    if base.endswith(MESH_SUFFIXES):
        return Path(base), None
    return None


def scene_name(scene_id: str) -> str:
    """A scene id fit for episode ids: a scene file's base name without its suffix or cell size; a house id as is."""
    base = str(scene_id).partition(CELL_TAG)[0]
    suffix = next((s for s in (".npy", *MESH_SUFFIXES) if base.endswith(s)), None)
    return str(scene_id) if suffix is None else Path(base).name[: -len(suffix)]


class SceneRouter:
    """The `Simulator` of whatever scene was loaded last: a house, a floor plan or a mesh (module doc)."""

    def __init__(self, config: SimConfig = SimConfig(), render: bool = True) -> None:
        """No scene is read until one is loaded; `render=False` builds no renderer (grids and scene graphs)."""
        self.config = config
        self.render = bool(render)
        self._embedded: Any = None
        self._files: dict[str, Any] = {}
        self._current: Any = None

    def _backend(self, scene_id: str) -> Any:
        found = scene_file(str(scene_id))
        if found is None:
            if self._embedded is None:
                from navmem.sim.embedded import embedded_factory, navigation_factory

                self._embedded = (embedded_factory if self.render else navigation_factory)(self.config)()
            return self._embedded
        if scene_id not in self._files:
            from navmem.sim.floorplan import FloorPlanSimulator

            path, cell = found
            if not path.is_file():
                raise NavmemError(f"scene {scene_id!r}: no such file {path}")
            self._files[scene_id] = (FloorPlanSimulator.from_map(path, cell, self.config, scene_id=scene_id)
                                     if cell is not None else
                                     FloorPlanSimulator.from_mesh(path, self.config, render=self.render,
                                                                  scene_id=scene_id))
        return self._files[scene_id]

    def load_scene(self, scene_id: str) -> None:
        """Switch to `scene_id`'s simulator (built on first use) and load the scene there."""
        self._current = self._backend(scene_id)
        self._current.load_scene(scene_id)

    def reset(self, episode: Any) -> Any:
        """Start `episode` on its scene's simulator."""
        self._current = self._backend(episode.scene_id)
        return self._current.reset(episode)

    def close(self) -> None:
        """Close every simulator built."""
        for sim in [self._embedded, *self._files.values()]:
            if sim is not None:
                sim.close()
        self._embedded, self._files, self._current = None, {}, None

    def __getattr__(self, name: str) -> Any:
        """Every other protocol call goes to the current scene's simulator (the embedded one before any)."""
        if name.startswith("__") or "_current" not in self.__dict__:
            raise AttributeError(name)  # copying and unpickling look for dunders before __init__ ran
        if self._current is None:
            self._current = self._backend("")
        return getattr(self._current, name)


def navigation_router(config: SimConfig) -> SceneRouter:
    """A router that renders nothing: what the evaluation's preflight checks episodes with."""
    return SceneRouter(config, render=False)

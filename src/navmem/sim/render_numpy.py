"""A vectorised numpy ray caster over the house's boxes: the GL fallback and the test reference.

It exploits two facts of this world: boxes only rotate about +y and the camera never pitches.
Parametrise the ray of pixel (row j, column i) by its z-depth t:

    p(t) = eye + t * (forward + x_i * right) + t * y_j * up

Its horizontal motion depends on the column alone, so the slab test in a box's xz footprint gives
one interval [te, tx] per (column, box) pair, shared by every row of that column; the y slab then
gives, per row, the interval where cam_height + t * y_j lies inside the box's vertical range. The
entry depth is max(te, t_y_enter), the exit min(tx, t_y_exit), exactly the 3-D slab test.

Work per frame is kept small by four cullings:
  1. boxes whose bounding circle misses the horizontal view wedge are dropped (`ConeCuller`, O(boxes));
  2. rays of the rows above the horizon climb and those below descend, so the upper rows only test
     boxes reaching above the camera and the lower rows only boxes reaching below it (two walks);
  3. per column, boxes are visited front to back by their horizontal entry te, which is a lower
     bound on any row's hit depth: once te exceeds the farthest depth already found in that column,
     nothing further in the column can be seen (exact occlusion culling; a full-height wall ends the
     walk, a doorway lets it continue into the next room);
  4. the walk handles a few candidates per column per vectorised step, trading some wasted tests
     for fewer Python iterations.
The walk's per-pixel arrays are float32 (depths in metres: ~1e-6 relative error is far below 1 cm).

Conventions (camera, depth, clipping, shading) are those of `navmem.sim.renderer`.
"""

from __future__ import annotations

import numpy as np

from navmem.scene.house import House
from navmem.sim.base import AgentState, SimConfig
from navmem.sim.camera import (
    NEAR,
    Camera,
    ConeCuller,
    Frame,
    camera_axes,
    house_boxes,
    shade,
)

_TINY = 1e-30  # replaces zero direction components so slab divisions give +-huge, never nan


def _safe(v: np.ndarray) -> np.ndarray:
    """v with exact zeros moved to +_TINY (keeps the sign of everything else)."""
    return np.where(v == 0.0, v.dtype.type(_TINY), v)


class NumpyRenderer:
    """Ray caster of a house (see the module docstring); same output contract as the GL renderer."""

    def __init__(self, house: House, config: SimConfig, batch: int = 3) -> None:
        """Precompute per-box and per-pixel constants; `batch` candidates per column per step."""
        self.camera = cam = Camera.from_config(config)
        self._batch = max(1, int(batch))
        boxes = house_boxes(house)
        self._n = boxes.count
        # float32 throughout the per-frame work: coordinates are metres within a house, so the
        # ~1e-6 relative error stays far below a millimetre, and the arrays move half the bytes
        f32 = np.float32
        self._cx = boxes.center[:, 0].astype(f32)
        self._cz = boxes.center[:, 2].astype(f32)
        self._hx = boxes.half[:, 0].astype(f32)
        self._hz = boxes.half[:, 2].astype(f32)
        self._y0 = boxes.center[:, 1] - boxes.half[:, 1]
        self._y1 = boxes.center[:, 1] + boxes.half[:, 1]
        self._cos = np.cos(boxes.yaw).astype(f32)
        self._sin = np.sin(boxes.yaw).astype(f32)
        self._culler = ConeCuller(boxes, cam)
        # outward normals of the four side faces, rotated by the box yaw: +x, -x, +z, -z
        cos, sin = np.cos(boxes.yaw), np.sin(boxes.yaw)
        ax = np.stack([cos, np.zeros(self._n), -sin], axis=1)
        az = np.stack([sin, np.zeros(self._n), cos], axis=1)
        self._shade_side = np.stack([shade(ax), shade(-ax), shade(az), shade(-az)], axis=1).astype(f32)  # (N, 4)
        # one extra sentinel box (index N) stands for "nothing hit": black, id -1
        self._color255 = np.vstack([boxes.color * 255.0, np.zeros((1, 3))]).astype(np.float32)
        self._ids = np.append(boxes.instance_id, np.int32(-1)).astype(np.int32)
        self._col_x = cam.column_x()  # (W,) float64: combined with the heading, then cast
        row_y = cam.row_y()  # (H,)
        # the horizon row of an odd height (y = 0) joins the lower rows, so it takes 1/y = -huge there
        self._inv_y32 = (1.0 / np.where(row_y == 0.0, -_TINY, row_y)).astype(np.float32)
        self._n_up = int((row_y > 0.0).sum())  # rows above the horizon come first (row 0 is the top)
        # a ray going down enters a box through its top face (normal +y), going up through the bottom
        top = float(shade(np.array([0.0, 1.0, 0.0])))
        bottom = float(shade(np.array([0.0, -1.0, 0.0])))
        self._shade_y32 = np.where(row_y < 0.0, top, bottom).astype(np.float32)  # (H,)
        self._max_depth = cam.max_depth

    def render(self, state: AgentState) -> Frame:
        """(rgb, depth, semantic) for the agent state."""
        cam = self.camera
        w, h = cam.width, cam.height
        forward, right = camera_axes(state)
        ex, ez = float(state.position[0]), float(state.position[2])
        # float32 halves the memory traffic of the walk; depths are metres, so ~1e-6 relative is plenty
        best = np.full((w, h), np.inf, dtype=np.float32)
        best_box = np.full((w, h), self._n, dtype=np.int32)  # the sentinel: nothing hit
        best_shade = np.zeros((w, h), dtype=np.float32)
        keep, _ = self._culler.visible(state)
        if keep.size:
            self._cast(keep, ex, float(state.position[1]), ez, forward, right, best, best_box, best_shade)
        return self._compose(best.T, best_box.T, best_shade.T)

    def _cast(
        self,
        keep: np.ndarray,
        ex: float,
        base_y: float,
        ez: float,
        forward: np.ndarray,
        right: np.ndarray,
        best: np.ndarray,
        best_box: np.ndarray,
        best_shade: np.ndarray,
    ) -> None:
        """Fill best / best_box / best_shade (all (W, H)) with the nearest hits among boxes `keep`."""
        f32 = np.float32
        cos, sin = self._cos[keep], self._sin[keep]  # (K,) float32
        # column ray directions (horizontal part), then into each box's frame: (W, K), float32
        dwx = (forward[0] + self._col_x * right[0]).astype(f32)[:, None]
        dwz = (forward[2] + self._col_x * right[2]).astype(f32)[:, None]
        dlx = _safe(cos * dwx - sin * dwz)
        dlz = _safe(sin * dwx + cos * dwz)
        rx, rz = f32(ex) - self._cx[keep], f32(ez) - self._cz[keep]
        ox, oz = cos * rx - sin * rz, sin * rx + cos * rz
        hx, hz = self._hx[keep], self._hz[keep]
        inv_x, inv_z = f32(1.0) / dlx, f32(1.0) / dlz
        ax1, ax2 = (-hx - ox) * inv_x, (hx - ox) * inv_x
        az1, az2 = (-hz - oz) * inv_z, (hz - oz) * inv_z
        tnx, tnz = np.minimum(ax1, ax2), np.minimum(az1, az2)
        te = np.maximum(tnx, tnz)
        tx = np.minimum(np.maximum(ax1, ax2), np.maximum(az1, az2))
        # which side face the ray enters through: +x if it moves towards -x, and so on
        side = np.where(tnx > tnz, np.where(dlx < 0.0, 0, 1), np.where(dlz < 0.0, 2, 3))
        side_shade = self._shade_side[keep[None, :], side]  # (W, K)
        hits = (te < tx) & (tx > NEAR)
        h_cam = float(base_y) + self.camera.height_m
        y0 = (self._y0[keep] - h_cam).astype(np.float32)
        y1 = (self._y1[keep] - h_cam).astype(np.float32)
        # Rays of the upper rows climb, so they can only meet boxes reaching above the camera, and
        # the lower rows only boxes reaching below it: two independent, smaller walks. In each half
        # the sign of 1/y_j is fixed, which fixes which y face is the entry.
        up = self._n_up
        halves = ((slice(0, up), y1 > 0.0, y0, y1), (slice(up, self.camera.height), y0 < 0.0, y1, y0))
        for rows, relevant, y_in, y_out in halves:
            if rows.start == rows.stop:
                continue
            self._walk(rows, hits & relevant[None, :], te, tx, side_shade, y_in, y_out, keep,
                       best[:, rows], best_box[:, rows], best_shade[:, rows])

    def _walk(
        self,
        rows: slice,
        hits: np.ndarray,
        te: np.ndarray,
        tx: np.ndarray,
        side_shade: np.ndarray,
        y_in: np.ndarray,
        y_out: np.ndarray,
        keep: np.ndarray,
        best: np.ndarray,
        best_box: np.ndarray,
        best_shade: np.ndarray,
    ) -> None:
        """Front-to-back walk of each column's candidates over one half of the rows (views updated in place).

        y_in / y_out: per kept box, the relative height (box y - camera y) of the face a ray of these
        rows enters / leaves through, so t = y * (1 / y_j) gives the y-slab interval directly.
        """
        n_cand = int(hits.sum(axis=1).max()) if hits.size else 0
        if n_cand == 0:
            return
        te_key = np.where(hits, te, np.float32(np.inf))
        order = np.argsort(te_key, axis=1, kind="stable")[:, :n_cand]
        te_sorted = np.take_along_axis(te_key, order, axis=1)
        inv_y = self._inv_y32[rows]
        shade_y = self._shade_y32[rows]
        step = self._batch
        for k in range(0, n_cand, step):
            bound = best.max(axis=1)  # farthest depth found so far in each column
            cols = np.nonzero(te_sorted[:, k] < bound)[0]
            if cols.size == 0:
                break
            kk = order[cols, k:k + step]  # the next candidates of each live column, front to back
            # a candidate beyond its column's bound cannot be seen: give it an empty interval
            te_c = np.where(te_sorted[cols, k:k + step] < bound[cols, None], te_sorted[cols, k:k + step], np.inf)
            tx_c = tx[cols[:, None], kk]
            sh_c = side_shade[cols[:, None], kk]
            cur = best[cols]
            cur_box = best_box[cols]
            cur_sh = best_shade[cols]
            for b in range(kk.shape[1]):
                kb = kk[:, b]
                t_in = y_in[kb, None] * inv_y
                enter = np.maximum(te_c[:, b, None], t_in)
                exit_ = np.minimum(tx_c[:, b, None], y_out[kb, None] * inv_y)
                # strict < keeps the earlier candidate on ties, as a serial front-to-back walk would
                better = (enter < exit_) & (enter > NEAR) & (enter < cur)
                cur = np.where(better, enter, cur)
                cur_box = np.where(better, keep[kb, None], cur_box)
                cur_sh = np.where(better, np.where(t_in > te_c[:, b, None], shade_y, sh_c[:, b, None]), cur_sh)
            best[cols] = cur
            best_box[cols] = cur_box
            best_shade[cols] = cur_sh

    def _compose(self, best: np.ndarray, best_box: np.ndarray, best_shade: np.ndarray) -> Frame:
        """Images from the per-pixel nearest hit (arrays (H, W), possibly transposed views)."""
        depth = np.minimum(best, np.float32(self._max_depth))  # no hit is inf: it reads max_depth
        semantic = self._ids[best_box]
        # shade <= AMBIENT + DIFFUSE = 1, so no clipping; + 0.5 then truncation rounds as GL does
        rgb = (self._color255[best_box] * best_shade[..., None] + np.float32(0.5)).astype(np.uint8)
        return np.ascontiguousarray(rgb), np.ascontiguousarray(depth), np.ascontiguousarray(semantic)

    def close(self) -> None:
        """Nothing to release; present for the Renderer protocol."""

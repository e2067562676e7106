"""``rgb_array`` frames drawn with numpy alone: the bone layers the drill has met, the drill
itself, and the recent thrust trace. No fonts, no matplotlib."""

from __future__ import annotations

import numpy as np

HEIGHT, WIDTH = 360, 480
#: Steps of history kept per env (2 s at the default 10 ms step).
HISTORY = 200
#: Layer colours: air, soft_near, near_cortex, medulla, far_cortex, soft_far, critical.
LAYER_RGB = np.array(
    [[255, 255, 255], [250, 200, 190], [235, 225, 200], [205, 165, 110], [235, 225, 200], [250, 200, 190], [200, 40, 40]], dtype=np.uint8
)
DEPTH_RANGE_M = (-1e-3, 40e-3)
DRILL_DIAMETER_M = 3.2e-3


class NoTrace:
    """Stands in for :class:`Trace` when nothing is rendered."""

    def clear(self, mask=None) -> None:
        pass

    def add(self, info) -> None:
        pass


class Trace:
    """A ring buffer of (depth, layer, thrust) per env, for drawing."""

    def __init__(self, num_envs: int):
        self.depth = np.zeros((HISTORY, num_envs))
        self.layer = np.zeros((HISTORY, num_envs), dtype=np.uint8)
        self.thrust = np.zeros((HISTORY, num_envs))
        self.count = np.zeros(num_envs, dtype=np.int64)
        # Deepest depth reached per layer boundary crossing, to paint the layers met.
        self.layers_met: list[list[tuple[float, int]]] = [[] for _ in range(num_envs)]

    def clear(self, mask=None) -> None:
        idx = np.arange(self.count.size) if mask is None else np.flatnonzero(np.asarray(mask))
        self.count[idx] = 0
        for i in idx:
            self.layers_met[i] = []

    def add(self, info) -> None:
        k = self.count % HISTORY
        envs = np.arange(self.count.size)
        self.depth[k, envs] = info["depth_m"]
        self.layer[k, envs] = info["layer"]
        self.thrust[k, envs] = info["thrust_n"]
        for i in envs:
            met = self.layers_met[i]
            if not met or met[-1][1] != int(info["layer"][i]):
                met.append((float(info["depth_m"][i]), int(info["layer"][i])))
        self.count += 1

    def _recent(self, i: int):
        n = int(min(self.count[i], HISTORY))
        order = (np.arange(int(self.count[i]) - n, int(self.count[i]))) % HISTORY
        return self.depth[order, i], self.thrust[order, i]

    def frame(self, i: int) -> np.ndarray:
        img = np.full((HEIGHT, WIDTH, 3), 255, dtype=np.uint8)
        lo, hi = DEPTH_RANGE_M
        row = lambda d: int(np.clip((d - lo) / (hi - lo) * (HEIGHT - 1), 0, HEIGHT - 1))
        # Left panel: the bone column, painted with the layers met so far; below, unknown grey.
        x0, x1 = 20, 200
        depths, thrusts = self._recent(i)
        current = depths[-1] if len(depths) else 0.0
        img[row(0.0) :, x0:x1] = 225
        met = self.layers_met[i]
        for (d_start, layer), nxt in zip(met, met[1:] + [(current, -1)]):
            img[row(max(d_start, 0.0)) : row(nxt[0]) + 1, x0:x1] = LAYER_RGB[layer]
        # The drill: a shank down to the cone, the cone down to the apex.
        px_per_m = (HEIGHT - 1) / (hi - lo)
        half = max(2, int(DRILL_DIAMETER_M / 2 * px_per_m * 3))  # drawn 3× wide to be seen
        centre = (x0 + x1) // 2
        apex = row(current)
        cone = max(1, int(half / 3))
        img[: max(apex - cone, 0), centre - half : centre + half] = (90, 90, 100)
        for r in range(max(apex - cone, 0), apex + 1):
            w = max(1, int(half * (apex - r) / cone))
            img[r, centre - w : centre + w] = (90, 90, 100)
        # Right panel: thrust over the last HISTORY steps.
        px0, px1, py0, py1 = 230, 470, 20, HEIGHT - 20
        img[py0:py1, px0] = 0
        img[py1, px0:px1] = 0
        if len(thrusts) > 1:
            top = max(250.0, float(thrusts.max()) * 1.1)
            xs = np.linspace(px0 + 1, px1 - 1, len(thrusts))
            ys = py1 - np.clip(thrusts / top, 0, 1) * (py1 - py0)
            for (xa, ya), (xb, yb) in zip(zip(xs, ys), zip(xs[1:], ys[1:])):
                n = int(max(abs(xb - xa), abs(yb - ya))) + 1
                img[np.linspace(ya, yb, n).astype(int), np.linspace(xa, xb, n).astype(int)] = (30, 90, 200)
        return img

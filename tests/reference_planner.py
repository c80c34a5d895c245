"""Reference uniform-cost search (Dijkstra) for the A* optimality tests.

Written independently of ground_station.planner.kernel: its own successor generation, its own
validity checks (built on deformation.segment_min_lambda1 / deformation_eigenvalues and
geometry.segment_clearance_m) and its own edge cost (presence.PresenceField.evaluate), following
the model stated in the kernel's docstring:

* a move displaces every leader by h * dp, h in {-1, 0, 1}^2; "all leaders stay" is a move only
  when the presence field moves (then the step index k is part of the state, capped at the
  first step after which the field is static);
* a move is valid if the leaders stay on the grid, lambda_1 of U_CD at the successor and its
  exact minimum over the segment are >= lambda_min, and the hull of the six vertices is at
  least epsilon + delta from every zone;
* edge cost = zeta_s * sum_l |P_l,n - P_l,c| plus
    exposure: zeta_h * dt * sum_i integral_0^1 Pr(r_i(beta(s)), t_c + s dt) ds  (3-point
              Gauss-Legendre in s, beta the quintic, r_i linear in beta between its endpoints)
    paper:    zeta_h * sum_l |Pr(P_l,n, t_c + dt) - Pr(P_l,c, t_c)|.
"""

from __future__ import annotations

import heapq
import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ground_station.deformation import (
    alpha_weights,
    deformation_eigenvalues,
    safety_bounds,
    segment_min_lambda1,
)
from ground_station.geometry import segment_clearance_m
from ground_station.scenario import Scenario

FloatArray = npt.NDArray[np.float64]

Config = tuple[int, int, int, int, int, int]  # (i1, j1, i2, j2, i3, j3) grid indices


def _gauss_legendre_01() -> tuple[FloatArray, FloatArray]:
    x, w = np.polynomial.legendre.leggauss(3)
    return 0.5 * (x + 1.0), 0.5 * w


GL_S, GL_W = _gauss_legendre_01()
GL_BETA = 10.0 * GL_S**3 - 15.0 * GL_S**4 + 6.0 * GL_S**5


class NodeLimitError(RuntimeError):
    """The reference search hit its node limit."""


@dataclass
class Reference:
    """Validity and cost of moves of one scenario, computed the slow, obvious way."""

    scenario: Scenario

    def __post_init__(self) -> None:
        s = self.scenario
        self.dp = s.dp_m
        self.x0 = s.bounds.x_min_m
        self.y0 = s.bounds.y_min_m
        self.nx = round((s.bounds.x_max_m - s.bounds.x_min_m) / s.dp_m) + 1
        self.ny = round((s.bounds.y_max_m - s.bounds.y_min_m) / s.dp_m) + 1
        self.tri0 = s.leaders_initial
        self.e0 = np.column_stack([self.tri0[1] - self.tri0[0], self.tri0[2] - self.tri0[0]])
        self.e0_inv = np.linalg.inv(self.e0)
        self.alphas = alpha_weights(self.tri0, s.everyone_initial)
        self.lambda_min = safety_bounds(
            s.leaders_initial, s.followers_initial, s.epsilon_m, s.delta_m
        ).lambda_min
        self.clearance = s.epsilon_m + s.delta_m
        self.zones = s.zones
        self.time_varying = s.presence.time_varying and s.zeta_h > 0.0
        if self.time_varying:
            t_static = max(b.t_end_s for b in s.presence.bumps if b.moving)
            self.nt = math.ceil(t_static / s.dt_s) + 1
        else:
            self.nt = 1
        steps = [h for h in itertools.product((-1, 0, 1), repeat=6) if self.time_varying or any(h)]
        self.moves = np.array(steps, dtype=np.int64)
        self._shape_cache: dict[tuple[int, ...], bool] = {}

    # ---- geometry of configurations --------------------------------------------------------

    def positions(self, idx: npt.NDArray[np.integer[Any]]) -> FloatArray:
        """(..., 3, 2) leader positions of (..., 6) grid indices."""
        ij = np.asarray(idx, dtype=np.float64)
        out = np.empty((*ij.shape[:-1], 3, 2))
        out[..., 0] = self.x0 + self.dp * ij[..., 0::2]
        out[..., 1] = self.y0 + self.dp * ij[..., 1::2]
        return out

    def config_of(self, tri: FloatArray) -> Config:
        ij = np.rint((np.asarray(tri) - [self.x0, self.y0]) / self.dp).astype(int)
        return tuple(int(v) for v in ij.reshape(-1))  # type: ignore[return-value]

    def q_of(self, tri: FloatArray) -> FloatArray:
        tri = np.asarray(tri, dtype=np.float64)
        e = np.stack([tri[..., 1, :] - tri[..., 0, :], tri[..., 2, :] - tri[..., 0, :]], axis=-1)
        return np.asarray(e @ self.e0_inv)

    # ---- validity --------------------------------------------------------------------------

    def on_grid(self, idx: npt.NDArray[np.int64]) -> npt.NDArray[np.bool_]:
        i = idx[..., 0::2]
        j = idx[..., 1::2]
        return np.asarray(np.all((i >= 0) & (i < self.nx) & (j >= 0) & (j < self.ny), axis=-1))

    def shape_valid(self, tri_c: FloatArray, tri_n: FloatArray) -> bool:
        """lambda_1 >= lambda_min at the successor and over the whole segment.

        Depends only on the leader differences, so it is cached on them.
        """
        key = tuple(
            np.rint(np.concatenate([tri_c[1:] - tri_c[0], tri_n[1:] - tri_n[0]]) / self.dp)
            .astype(int)
            .ravel()
            .tolist()
        )
        hit = self._shape_cache.get(key)
        if hit is None:
            qc, qn = self.q_of(tri_c), self.q_of(tri_n)
            hit = bool(
                float(deformation_eigenvalues(qn)[0]) >= self.lambda_min
                and segment_min_lambda1(qc, qn)[0] >= self.lambda_min
            )
            self._shape_cache[key] = hit
        return hit

    def move_valid(self, tri_c: FloatArray, tri_n: FloatArray) -> bool:
        """Validity of one move between two on-grid configurations."""
        if not self.shape_valid(tri_c, tri_n):
            return False
        return not (self.zones and segment_clearance_m(tri_c, tri_n, self.zones) < self.clearance)

    # ---- cost --------------------------------------------------------------------------------

    def edge_costs(self, tri_c: FloatArray, tris_n: FloatArray, k_c: int) -> FloatArray:
        """Costs of moves from one configuration to many, (E, 3, 2) -> (E,)."""
        s = self.scenario
        tris_n = np.asarray(tris_n, dtype=np.float64).reshape(-1, 3, 2)
        dist = np.linalg.norm(tris_n - tri_c[None], axis=-1).sum(axis=-1)
        cost = s.zeta_s * dist
        if s.zeta_h <= 0.0 or not s.presence.bumps:
            return np.asarray(cost)
        t_c = k_c * s.dt_s
        field = s.presence
        if s.cost_model == "exposure":
            r_c = self.alphas @ tri_c  # (N, 2)
            r_n = np.einsum("nl,elj->enj", self.alphas, tris_n)  # (E, N, 2)
            exposure = np.zeros(tris_n.shape[0])
            for s_q, w_q, b_q in zip(GL_S, GL_W, GL_BETA, strict=True):
                r_q = (1.0 - b_q) * r_c[None] + b_q * r_n
                pr = field.evaluate(r_q[..., 0], r_q[..., 1], t_c + s_q * s.dt_s)
                exposure += w_q * pr.sum(axis=-1)
            return np.asarray(cost + s.zeta_h * s.dt_s * exposure)
        pr_c = field.evaluate(tri_c[:, 0], tri_c[:, 1], t_c)
        pr_n = field.evaluate(tris_n[..., 0], tris_n[..., 1], t_c + s.dt_s)
        return np.asarray(cost + s.zeta_h * np.abs(pr_n - pr_c[None]).sum(axis=-1))

    # ---- successors --------------------------------------------------------------------------

    def successors(self, cfg: Config, k: int) -> list[tuple[Config, int, float]]:
        """Valid successors (config, step index, edge cost) of a state."""
        cur = np.array(cfg, dtype=np.int64)
        nxt = cur[None] + self.moves
        nxt = nxt[self.on_grid(nxt)]
        tri_c = self.positions(cur)
        tris_n = self.positions(nxt)
        lam_n = deformation_eigenvalues(self.q_of(tris_n))[0]
        keep = lam_n >= self.lambda_min
        nxt, tris_n = nxt[keep], tris_n[keep]
        # shape validity (lambda_1 over the segment) depends on the leader differences only
        legs = np.concatenate([cur[2:4] - cur[:2], cur[4:6] - cur[:2]])
        legs_n = np.concatenate([nxt[:, 2:4] - nxt[:, :2], nxt[:, 4:6] - nxt[:, :2]], axis=1)
        ok = np.empty(nxt.shape[0], dtype=bool)
        for e in range(nxt.shape[0]):
            key = (*legs.tolist(), *legs_n[e].tolist())
            hit = self._shape_cache.get(key)
            if hit is None:
                hit = self.shape_valid(tri_c, tris_n[e])
            ok[e] = hit
        nxt, tris_n = nxt[ok], tris_n[ok]
        if self.zones:
            clear = np.array(
                [segment_clearance_m(tri_c, t, self.zones) >= self.clearance for t in tris_n] + [],
                dtype=bool,
            ).reshape(-1)
            nxt, tris_n = nxt[clear.astype(bool)], tris_n[clear.astype(bool)]
        if nxt.shape[0] == 0:
            return []
        costs = self.edge_costs(tri_c, tris_n, k)
        k_n = min(k + 1, self.nt - 1) if self.time_varying else 0
        return [
            (tuple(int(v) for v in n), k_n, float(c))  # type: ignore[misc]
            for n, c in zip(nxt, costs, strict=True)
        ]

    def path_cost(self, configurations_xy_m: FloatArray) -> float:
        """Re-check every move of a path (raises AssertionError if one is invalid); its cost."""
        conf = np.asarray(configurations_xy_m, dtype=np.float64)
        total = 0.0
        k = 0
        for a, b in itertools.pairwise(conf):
            ia, ib = np.array(self.config_of(a)), np.array(self.config_of(b))
            assert np.allclose(self.positions(ia), a, atol=1e-9), "off-grid configuration"
            assert np.allclose(self.positions(ib), b, atol=1e-9), "off-grid configuration"
            step = ib - ia
            assert np.all(np.abs(step) <= 1), f"leader moved more than dp: {a} -> {b}"
            assert self.time_varying or np.any(step != 0), "'all stay' in a static field"
            assert bool(self.on_grid(ib)), "left the grid"
            assert self.move_valid(a, b), f"invalid move {a.tolist()} -> {b.tolist()}"
            total += float(self.edge_costs(a, b[None], k)[0])
            k = min(k + 1, self.nt - 1) if self.time_varying else 0
        return total


def uniform_cost_search(ref: Reference, node_limit: int = 50_000) -> tuple[float, list[Config]]:
    """Dijkstra from the initial to the target leader configuration: (cost, configurations)."""
    start = ref.config_of(ref.scenario.leaders_initial)
    goal = ref.config_of(ref.scenario.leaders_target)
    best: dict[tuple[Config, int], float] = {(start, 0): 0.0}
    parent: dict[tuple[Config, int], tuple[Config, int] | None] = {(start, 0): None}
    closed: set[tuple[Config, int]] = set()
    heap: list[tuple[float, tuple[Config, int]]] = [(0.0, (start, 0))]
    expanded = 0
    while heap:
        g, state = heapq.heappop(heap)
        if state in closed or g > best[state]:
            continue
        closed.add(state)
        if state[0] == goal:
            path: list[Config] = []
            cur: tuple[Config, int] | None = state
            while cur is not None:
                path.append(cur[0])
                cur = parent[cur]
            return g, path[::-1]
        expanded += 1
        if expanded > node_limit:
            raise NodeLimitError(f"reference UCS exceeded {node_limit} expansions")
        for cfg, k, c in ref.successors(*state):
            nstate = (cfg, k)
            if nstate in closed:
                continue
            gn = g + c
            if gn < best.get(nstate, math.inf):
                best[nstate] = gn
                parent[nstate] = state
                heapq.heappush(heap, (gn, nstate))
    raise NodeLimitError("reference UCS exhausted the reachable space without the target")

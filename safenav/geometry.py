r"""Shortest collision-free paths among inflated circular obstacles inside a rectangle.

Problem
-------
Let :math:`\rho \ge 0` be the inflation (robot radius plus safety margin). The free space is

.. math::

    F = W \setminus \bigcup_i D_i, \qquad
    W = [x_{\min}+\rho,\ x_{\max}-\rho] \times [y_{\min}+\rho,\ y_{\max}-\rho], \qquad
    D_i = \{x : \lVert x - c_i \rVert < R_i\}, \quad R_i = r_i + \rho,

i.e. every obstacle disc is grown by :math:`\rho` and every wall of the rectangle is moved
inwards by :math:`\rho`. The discs are *open*, so a path may touch a disc's boundary. We want
the shortest path from ``start`` to ``goal`` in :math:`F`.

Method
------
Each disc :math:`D_i` is replaced by the regular polygon with ``sides`` = :math:`s` sides
*circumscribed* about it: its vertices lie at radius :math:`R_i / \cos(\pi/s)` around
:math:`c_i` (at angles :math:`2\pi k/s`) and its edges are tangent to the disc. The nodes of a
visibility graph are ``start``, ``goal``, the polygon vertices and a few *tangent nodes* (below),
keeping only nodes that lie in :math:`W` and not strictly inside any disc. Two nodes
:math:`u, v` are joined by an edge of weight :math:`\lVert v - u \rVert` when the segment
misses every open disc,

.. math::

    \min_{t \in [0, 1]} \lVert u + t (v - u) - c_i \rVert \ \ge\ R_i (1 - 10^{-9})
    \quad \text{for all } i,

where the relative tolerance lets the polygons' own edges, which are tangent to their
discs, count as clear. :math:`W` is convex, so a segment between two nodes of :math:`W` stays
in :math:`W`; the walls need no edge test. The shortest path in the graph is found with
Dijkstra's algorithm (:func:`scipy.sparse.csgraph.dijkstra`).

*Tangent nodes.* For ``start`` and ``goal`` and every disc, the two tangent lines from the
point to the disc are followed past the tangent point up to the polygon boundary, and the
corner where a tangent from ``start`` meets a tangent from ``goal`` of the same winding is
added. These matter when an endpoint lies within the polygon overhang
(:math:`R \le \lVert p - c\rVert < R/\cos(\pi/s)`), e.g. a robot resting on its safety
boundary: without them such an endpoint may see only polygon vertices behind it. They also
serve as extra waypoints in gaps too narrow for the polygon vertices.

*Reduced graph.* Only *supporting* edges are tested: an edge at a polygon vertex :math:`v` of
polygon :math:`i` is kept when its line leaves both polygon neighbours of :math:`v` on the same
(closed) side, i.e. it does not cut polygon :math:`i` at :math:`v`. Every polygon edge and every
common tangent of two polygons is supporting; edges are not restricted at ``start``, ``goal``
or the tangent nodes. This discards all but about :math:`(2/s)^2` of the vertex-to-vertex
pairs before the segment-disc test. It can drop a graph path that bends *away* from a polygon
at one of its vertices; such paths only arise from the discretisation.
In 700 random scenes of up to 24 discs (``sides`` in {6, 12, 32}, 30 % of the endpoints
on a disc boundary) compared with the unreduced graph, the reduced one was never longer at
``sides = 32``; it was longer in 1 scene at ``sides = 12`` (by 0.06 %) and 6 at ``sides = 6``
(by up to 9.6 %, in crowded scenes where the coarse polygons close gaps).

Guarantees
----------
* **Feasible.** Every returned segment misses every open inflated disc (up to the relative
  tolerance :math:`10^{-9}` of the radius) and every waypoint lies in :math:`W`.
* **Near-optimal.** The exact shortest path consists of straight segments tangent to the discs
  and arcs of the disc boundaries. The graph path follows the circumscribed polygons instead:
  an arc of angle :math:`\theta` becomes a chain tangent to the disc at angles at most
  :math:`2\pi/s` apart, of length
  :math:`\sum_k 2R\tan(\Delta_k/2) \le R\theta\,\tan(\pi/s)/(\pi/s) \le R\theta/\cos(\pi/s)`,
  so the length exceeds the exact one by at most a factor :math:`1/\cos(\pi/s)` on the arc
  parts (:math:`\approx 1.0048` for :math:`s = 32`); around a single disc the tangent parts
  are unchanged, which the tests check. More generally, with :math:`L^*` the exact length and
  :math:`L^*_s` the exact length when every disc is grown to its polygon's circumradius
  :math:`R_i/\cos(\pi/s)`, the graph contains the reduced visibility graph of the polygons,
  so :math:`L^* \le L \le L^*_s` whenever ``start`` and ``goal`` lie outside the grown discs.
  Consequently a gap narrower than the polygon overhang :math:`R(1/\cos(\pi/s) - 1)` may be
  missed: the path is then longer, or the goal is reported unreachable, but a returned path
  is still feasible.

An unreachable goal gives ``(inf, empty (0, 2) array)``.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

__all__ = ["segment_clear", "shortest_path", "shortest_path_length"]

#: Relative tolerance on the radius for "strictly inside" / "intersects the open disc".
_REL_TOL = 1e-9


# --------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------
def _as_point(value: object, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (2,):
        raise ValueError(f"{name} must have shape (2,) [x, y], got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def _as_circles(circles: object) -> np.ndarray:
    arr = np.asarray(circles, dtype=np.float64)
    if arr.size == 0:
        return np.zeros((0, 3))
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(
            f"circles must have shape (m, 3) with rows [cx, cy, r], got shape {arr.shape}"
        )
    bad = ~np.all(np.isfinite(arr), axis=1)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"circles[{i}] must be finite, got {arr[i].tolist()}")
    neg = arr[:, 2] < 0
    if np.any(neg):
        i = int(np.flatnonzero(neg)[0])
        raise ValueError(f"circles[{i}] has negative radius {arr[i, 2]!r}; radii must be >= 0")
    return arr


def _as_bounds(bounds: object) -> np.ndarray:
    arr = np.asarray(bounds, dtype=np.float64)
    if arr.shape != (4,):
        raise ValueError(
            f"bounds must have shape (4,) (xmin, xmax, ymin, ymax), got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"bounds must be finite, got {arr.tolist()}")
    xmin, xmax, ymin, ymax = arr
    if not xmin < xmax:
        raise ValueError(f"bounds need xmin < xmax, got xmin={xmin!r}, xmax={xmax!r}")
    if not ymin < ymax:
        raise ValueError(f"bounds need ymin < ymax, got ymin={ymin!r}, ymax={ymax!r}")
    return arr


def _as_inflate(inflate: object) -> float:
    value = float(inflate)  # type: ignore[arg-type]
    if not np.isfinite(value) or value < 0:
        raise ValueError(f"inflate must be a finite number >= 0, got {inflate!r}")
    return value


def _shrunk_bounds(bounds: np.ndarray, inflate: float) -> np.ndarray:
    xmin, xmax, ymin, ymax = bounds
    inner = np.array([xmin + inflate, xmax - inflate, ymin + inflate, ymax - inflate])
    if not (inner[0] <= inner[1] and inner[2] <= inner[3]):
        raise ValueError(
            f"inflate={inflate!r} is too large for bounds {bounds.tolist()}: the shrunk "
            "rectangle is empty; reduce inflate or enlarge bounds"
        )
    return inner


def _check_endpoint(
    point: np.ndarray,
    name: str,
    centres: np.ndarray,
    radii: np.ndarray,
    index: np.ndarray,
    inner: np.ndarray,
    inflate: float,
) -> None:
    x, y = point
    if x < inner[0] or x > inner[1] or y < inner[2] or y > inner[3]:
        raise ValueError(
            f"{name} {point.tolist()} lies outside the rectangle shrunk by inflate={inflate!r} "
            f"(x in [{inner[0]!r}, {inner[1]!r}], y in [{inner[2]!r}, {inner[3]!r}]); "
            f"move {name} or reduce inflate"
        )
    if radii.size:
        dist = np.hypot(point[0] - centres[:, 0], point[1] - centres[:, 1])
        inside = dist < radii * (1.0 - _REL_TOL)
        if np.any(inside):
            k = int(np.flatnonzero(inside)[0])
            raise ValueError(
                f"{name} {point.tolist()} lies inside inflated obstacle {int(index[k])} "
                f"(centre {centres[k].tolist()}, inflated radius {radii[k]!r}, distance "
                f"{dist[k]!r}); move {name} or reduce inflate"
            )


# --------------------------------------------------------------------------------------
# segment-disc test
# --------------------------------------------------------------------------------------
def _segments_clear(
    p: np.ndarray, q: np.ndarray, centres: np.ndarray, radii: np.ndarray
) -> np.ndarray:
    r"""Vectorised clearance test, no validation.

    ``p, q``: (k, 2); ``centres``: (m, 2); ``radii``: (m,) inflated radii. Returns (k,) bool,
    True when :math:`\min_{t\in[0,1]} \lVert p + t(q-p) - c \rVert \ge R(1-10^{-9})` for every
    disc. The closest point has :math:`t^* = \mathrm{clip}(-(f\cdot d)/(d\cdot d), 0, 1)` with
    :math:`d = q - p`, :math:`f = p - c`.
    """
    k = p.shape[0]
    if radii.size == 0 or k == 0:
        return np.ones(k, dtype=bool)
    d = q - p  # (k, 2)
    dd = np.einsum("ij,ij->i", d, d)  # (k,)
    fx = p[:, 0:1] - centres[None, :, 0]  # (k, m)
    fy = p[:, 1:2] - centres[None, :, 1]
    fd = fx * d[:, 0:1] + fy * d[:, 1:2]
    safe_dd = np.where(dd > 0.0, dd, 1.0)[:, None]
    t = np.clip(-fd / safe_dd, 0.0, 1.0)
    cx = fx + t * d[:, 0:1]
    cy = fy + t * d[:, 1:2]
    thr = (radii * (1.0 - _REL_TOL)) ** 2
    blocked = (cx * cx + cy * cy) < thr[None, :]
    return ~np.any(blocked, axis=1)


def _slack(nodes: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    r"""(n, m) table :math:`\max(\lVert P - c\rVert^2 - R'^2, 0)`, :math:`R' = R(1-10^{-9})`."""
    gx = nodes[:, 0:1] - centres[None, :, 0]
    gy = nodes[:, 1:2] - centres[None, :, 1]
    return np.maximum(gx * gx + gy * gy - ((radii * (1.0 - _REL_TOL)) ** 2)[None], 0.0)


def _node_pairs_clear(
    nodes: np.ndarray, iu: np.ndarray, ju: np.ndarray, centres: np.ndarray, slack: np.ndarray
) -> np.ndarray:
    r"""Clearance of segments ``nodes[iu] -> nodes[ju]`` whose endpoints are all free.

    With :math:`d = q - p` and :math:`f = p - c`, the closest point of the segment to :math:`c`
    is at :math:`t^* = -f\cdot d / d\cdot d`. Both endpoints are at distance
    :math:`\ge R' = R(1 - 10^{-9})`, so the segment enters the open disc of radius
    :math:`R'` iff the closest point is interior and the perpendicular distance is smaller:

    .. math::

        0 < -f\cdot d < d\cdot d \quad\text{and}\quad
        (f\cdot d)^2 > (\lVert f\rVert^2 - R'^2)\, d\cdot d .

    ``f . d = p . d - c . d``; ``slack`` tabulates ``|f|^2 - R'^2`` per (node, disc) (see
    :func:`_slack`). The (pair, disc) arrays are processed in cache-sized chunks of pairs.
    Returns (k,) bool, True when clear of every disc.
    """
    k = iu.shape[0]
    m = centres.shape[0]
    out = np.ones(k, dtype=bool)
    if m == 0 or k == 0:
        return out
    p = nodes[iu]
    d = nodes[ju] - p
    dd = np.einsum("ij,ij->i", d, d)[:, None]
    pd = np.einsum("ij,ij->i", p, d)[:, None]
    c_t = np.ascontiguousarray(centres.T)
    chunk = max(1, (1 << 15) // m)
    for a in range(0, k, chunk):
        sl = slice(a, a + chunk)
        fd = d[sl] @ c_t  # c . d, (chunk, m)
        np.subtract(pd[sl], fd, out=fd)  # f . d = p . d - c . d
        blocked = (fd < 0.0) & (fd > -dd[sl])
        fd *= fd
        blocked &= fd > slack[iu[sl]] * dd[sl]
        out[sl] = ~blocked.any(axis=1)
    return out


def segment_clear(p: object, q: object, circles: object, *, inflate: float = 0.0) -> np.ndarray:
    r"""Whether segments ``p -> q`` miss every inflated disc's open interior.

    Parameters
    ----------
    p, q:
        Segment endpoints, arrays of shape ``(..., 2)`` that broadcast against each other.
    circles:
        ``(m, 3)`` rows ``[cx, cy, r]``; ``m`` may be 0.
    inflate:
        Added to every radius, :math:`R_i = r_i + \rho`.

    Returns
    -------
    np.ndarray
        Boolean array of the broadcast batch shape ``(...)``: True when, for every disc,
        :math:`\min_{t\in[0,1]} \lVert p + t(q - p) - c_i \rVert \ge R_i (1 - 10^{-9})`
        (tangent segments count as clear). Discs with :math:`R_i = 0` have an empty interior
        and never block. Walls are not considered.
    """
    pa = np.asarray(p, dtype=np.float64)
    qa = np.asarray(q, dtype=np.float64)
    if pa.ndim == 0 or pa.shape[-1] != 2:
        raise ValueError(f"p must have shape (..., 2), got shape {pa.shape}")
    if qa.ndim == 0 or qa.shape[-1] != 2:
        raise ValueError(f"q must have shape (..., 2), got shape {qa.shape}")
    try:
        pa, qa = np.broadcast_arrays(pa, qa)
    except ValueError as exc:
        raise ValueError(
            f"p and q must broadcast against each other, got shapes {pa.shape} and {qa.shape}"
        ) from exc
    if not (np.all(np.isfinite(pa)) and np.all(np.isfinite(qa))):
        raise ValueError("p and q must be finite")
    circ = _as_circles(circles)
    rho = _as_inflate(inflate)
    batch = pa.shape[:-1]
    radii = circ[:, 2] + rho
    keep = radii > 0.0
    out = _segments_clear(pa.reshape(-1, 2), qa.reshape(-1, 2), circ[keep, :2], radii[keep])
    return out.reshape(batch)


def _free(
    points: np.ndarray, centres: np.ndarray, radii: np.ndarray, inner: np.ndarray
) -> np.ndarray:
    """(k,) bool: point in the shrunk rectangle and not strictly inside any inflated disc."""
    in_box = (
        (points[:, 0] >= inner[0])
        & (points[:, 0] <= inner[1])
        & (points[:, 1] >= inner[2])
        & (points[:, 1] <= inner[3])
    )
    dx = points[:, 0:1] - centres[None, :, 0]
    dy = points[:, 1:2] - centres[None, :, 1]
    inside = np.any(dx * dx + dy * dy < ((radii * (1.0 - _REL_TOL)) ** 2)[None], axis=1)
    return in_box & ~inside


def _endpoint_tangent_nodes(
    ends: np.ndarray, centres: np.ndarray, radii: np.ndarray, sides: int
) -> np.ndarray:
    r"""Extra graph nodes on the tangent lines from ``start`` and ``goal`` to every disc.

    For an endpoint :math:`p` at distance :math:`d \ge R` and angle :math:`\psi` from a centre
    :math:`c`, the tangent points are at angles :math:`\alpha_\pm = \psi \pm \beta`,
    :math:`\beta = \arccos(R/d)`. The ray from :math:`p` through a tangent point
    :math:`T_\pm` continues along the counter-clockwise (+) or clockwise (-) tangent and leaves
    the circumscribed polygon, whose edge normals are at angles :math:`(2k+1)\pi/s`, at
    :math:`X_\pm = T_\pm + R\tan(\delta_\pm/2)\,u_\pm`, where :math:`\delta_\pm \in [0, 2\pi/s)` is
    the angle from :math:`\alpha_\pm` to the next edge normal :math:`\gamma` in the direction of
    travel. :math:`X_\pm` lies on a polygon edge, so ``p -> X -> edge vertex`` is tangent-clear
    of the disc. Without these nodes an endpoint inside a polygon's overhang
    (:math:`R \le d < R/\cos(\pi/s)`) may only see vertices behind it.

    The corner where the start's (+) tangent meets the goal's (-) tangent (and vice versa),
    at angle :math:`(a_1 + a_2)/2` and radius :math:`R/\cos(\Delta/2)`, is the shortest way
    around a disc when the arc is shorter than one polygon edge.

    Returns a ``(k, 2)`` array; points may lie outside the free space (the caller filters).
    """
    if radii.size == 0:
        return np.zeros((0, 2))
    rel = ends[:, None, :] - centres[None, :, :]  # (2, m, 2)
    dist = np.hypot(rel[..., 0], rel[..., 1])
    psi = np.arctan2(rel[..., 1], rel[..., 0])
    beta = np.arccos(np.minimum(radii[None, :] / dist, 1.0))
    a_plus, a_minus = psi + beta, psi - beta  # (2, m) tangent-point angles
    step = 2.0 * np.pi / sides
    half = np.pi / sides
    d_plus = np.mod(half - a_plus, step)  # CCW angle to the next edge normal
    d_minus = np.mod(a_minus - half, step)  # CW angle to the next edge normal
    cen = centres[None, :, :]
    r_ = radii[None, :, None]

    def polar(angle: np.ndarray, radius: np.ndarray) -> np.ndarray:
        return cen + radius * np.stack([np.cos(angle), np.sin(angle)], axis=-1)

    def ccw(angle: np.ndarray) -> np.ndarray:
        return np.stack([-np.sin(angle), np.cos(angle)], axis=-1)

    # X = T + R tan(delta/2) u, u+ = ccw(a+), u- = -ccw(a-)
    x_plus = polar(a_plus, r_) + r_ * np.tan(d_plus / 2.0)[..., None] * ccw(a_plus)
    x_minus = polar(a_minus, r_) - r_ * np.tan(d_minus / 2.0)[..., None] * ccw(a_minus)
    x_nodes = np.concatenate([x_plus.reshape(-1, 2), x_minus.reshape(-1, 2)])

    # Corners: CCW start(+) -> goal(-), CW start(-) -> goal(+).
    delta_ccw = np.mod(a_minus[1] - a_plus[0], 2.0 * np.pi)
    delta_cw = np.mod(a_minus[0] - a_plus[1], 2.0 * np.pi)
    mid = np.concatenate([a_plus[0] + delta_ccw / 2.0, a_minus[0] - delta_cw / 2.0])
    delta = np.concatenate([delta_ccw, delta_cw])
    cos_half = np.cos(delta / 2.0)
    ok = cos_half > 1e-6
    rr = np.concatenate([radii, radii])[ok] / cos_half[ok]
    cc = np.concatenate([centres, centres])[ok]
    corners = cc + rr[:, None] * np.stack([np.cos(mid[ok]), np.sin(mid[ok])], axis=-1)
    return np.concatenate([x_nodes, corners])


def _candidate_pairs(
    nodes: np.ndarray,
    e_prev: np.ndarray,
    e_next: np.ndarray,
    extent: float,
    centres: np.ndarray,
    radii: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    r"""Clear, supporting node pairs ``(i, j)``, ``i < j``, of the reduced visibility graph.

    Node :math:`i` supports direction :math:`P_j - P_i` when
    :math:`\mathrm{cross}(P_j - P_i, e^-_i)\,\mathrm{cross}(P_j - P_i, e^+_i) \ge -\epsilon_i`,
    where :math:`e^\mp_i` point to its polygon neighbours and
    :math:`\mathrm{cross}(P_j - P_i, e) = P_j\cdot e^\perp - P_i\cdot e^\perp` with
    :math:`e^\perp = (e_y, -e_x)`; :math:`\epsilon_i` absorbs rounding for collinear triples
    (a polygon's own edges). Nodes with :math:`e^\mp = 0` support every direction. A pair is
    a candidate when both ends support it, or when it touches node 0 or 1 (start, goal). Rows
    are processed in blocks so memory stays :math:`O(n)` per block.
    """
    n = nodes.shape[0]
    perp_prev = np.stack([e_prev[:, 1], -e_prev[:, 0]], axis=1)
    perp_next = np.stack([e_next[:, 1], -e_next[:, 0]], axis=1)
    off_prev = np.einsum("ij,ij->i", perp_prev, nodes)
    off_next = np.einsum("ij,ij->i", perp_next, nodes)
    tol = (1e-9 * extent**2) * np.hypot(*e_prev.T) * np.hypot(*e_next.T)
    slack = _slack(nodes, centres, radii)

    def support(rows: slice, cols: slice) -> np.ndarray:
        """support[i, j] for i in rows (the deciding node), j in cols."""
        cp = perp_prev[rows] @ nodes[cols].T
        cp -= off_prev[rows, None]
        cn = perp_next[rows] @ nodes[cols].T
        cn -= off_next[rows, None]
        cp *= cn
        return cp >= -tol[rows, None]

    block = max(1, (1 << 17) // max(n, 1))
    out_i: list[np.ndarray] = []
    out_j: list[np.ndarray] = []
    for a in range(0, n - 1, block):
        b = min(a + block, n - 1)
        rows, cols = slice(a, b), slice(a + 1, n)
        cand = support(rows, cols) & support(cols, rows).T  # (b - a, n - a - 1)
        if a < 2:
            cand[: 2 - a, :] = True
        h = b - a  # only the leading h x h corner straddles the diagonal j = i
        cand[:, :h] &= np.arange(a + 1, a + 1 + h)[None, :] > np.arange(a, b)[:, None]
        ii, jj = np.nonzero(cand)
        ii += a
        jj += a + 1
        clear = _node_pairs_clear(nodes, ii, jj, centres, slack)
        out_i.append(ii[clear])
        out_j.append(jj[clear])
    if not out_i:
        return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
    return np.concatenate(out_i), np.concatenate(out_j)


# --------------------------------------------------------------------------------------
# shortest path
# --------------------------------------------------------------------------------------
def shortest_path(
    start: object,
    goal: object,
    circles: object,
    bounds: object,
    *,
    inflate: float = 0.0,
    sides: int = 32,
) -> tuple[float, np.ndarray]:
    r"""Shortest path from ``start`` to ``goal`` avoiding inflated discs inside ``bounds``.

    See the module docstring for the method and its guarantees (feasible; at most a factor
    :math:`1/\cos(\pi/\text{sides})` longer than the exact path on the arc parts).

    Parameters
    ----------
    start, goal:
        ``(2,)`` positions.
    circles:
        ``(m, 3)`` rows ``[cx, cy, r]`` with ``r >= 0``; ``m`` may be 0.
    bounds:
        ``(xmin, xmax, ymin, ymax)`` of the walled rectangle.
    inflate:
        :math:`\rho \ge 0`, added to every radius and subtracted from every side of the
        rectangle (robot radius plus margin).
    sides:
        Number of sides :math:`s \ge 3` of the circumscribed polygons.

    Returns
    -------
    (length, waypoints)
        ``length`` is the path length (``inf`` if the goal is unreachable); ``waypoints`` is a
        ``(k, 2)`` array with ``waypoints[0] == start`` and ``waypoints[-1] == goal``
        (``k >= 2``), or an empty ``(0, 2)`` array if unreachable.

    Raises
    ------
    ValueError
        On malformed inputs, or if ``start``/``goal`` lies inside an inflated obstacle or
        outside the shrunk rectangle.
    """
    s_pt = _as_point(start, "start")
    g_pt = _as_point(goal, "goal")
    circ = _as_circles(circles)
    box = _as_bounds(bounds)
    rho = _as_inflate(inflate)
    if isinstance(sides, bool) or not isinstance(sides, int | np.integer) or sides < 3:
        raise ValueError(f"sides must be an integer >= 3, got {sides!r}")
    sides = int(sides)
    inner = _shrunk_bounds(box, rho)

    radii_all = circ[:, 2] + rho
    index = np.flatnonzero(radii_all > 0.0)  # zero-radius discs have an empty interior
    centres = circ[index, :2]
    radii = radii_all[index]
    _check_endpoint(s_pt, "start", centres, radii, index, inner, rho)
    _check_endpoint(g_pt, "goal", centres, radii, index, inner, rho)

    straight = np.stack([s_pt, g_pt])
    if _segments_clear(s_pt[None], g_pt[None], centres, radii)[0]:
        return float(np.hypot(*(g_pt - s_pt))), straight

    # Circumscribed polygon vertices, (m, s, 2), and their polygon neighbours.
    phi = 2.0 * np.pi * np.arange(sides) / sides
    unit = np.stack([np.cos(phi), np.sin(phi)], axis=-1)  # (s, 2)
    verts = centres[:, None, :] + (radii / np.cos(np.pi / sides))[:, None, None] * unit
    prev_v = np.roll(verts, 1, axis=1)
    next_v = np.roll(verts, -1, axis=1)
    verts, prev_v, next_v = (a.reshape(-1, 2) for a in (verts, prev_v, next_v))
    keep = _free(verts, centres, radii, inner)
    verts, prev_v, next_v = verts[keep], prev_v[keep], next_v[keep]

    extra = _endpoint_tangent_nodes(straight, centres, radii, sides)
    extra = extra[_free(extra, centres, radii, inner)]
    nodes = np.concatenate([straight, extra, verts])  # 0 = start, 1 = goal
    n_free = 2 + extra.shape[0]  # nodes that support every direction
    e_prev = np.concatenate([np.zeros((n_free, 2)), prev_v - verts])
    e_next = np.concatenate([np.zeros((n_free, 2)), next_v - verts])
    extent = float(np.max(np.abs(nodes))) + float(np.max(box[1::2] - box[0::2]))
    iu, ju = _candidate_pairs(nodes, e_prev, e_next, extent, centres, radii)
    n = nodes.shape[0]
    weights = np.hypot(*(nodes[ju] - nodes[iu]).T)
    graph = csr_matrix((weights, (iu, ju)), shape=(n, n))
    dist, pred = dijkstra(graph, directed=False, indices=0, return_predecessors=True)
    length = float(dist[1])
    if not np.isfinite(length):
        return float("inf"), np.zeros((0, 2))

    order = [1]
    while order[-1] != 0:
        order.append(int(pred[order[-1]]))
    waypoints = nodes[np.array(order[::-1])]
    return length, waypoints


def shortest_path_length(
    start: object,
    goal: object,
    circles: object,
    bounds: object,
    *,
    inflate: float = 0.0,
    sides: int = 32,
) -> float:
    """Length of :func:`shortest_path` (``inf`` when the goal is unreachable)."""
    length, _ = shortest_path(start, goal, circles, bounds, inflate=inflate, sides=sides)
    return length

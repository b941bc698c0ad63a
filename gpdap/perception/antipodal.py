"""A CPU grasp detector that needs no weights: GPG-style candidates scored by antipodal quality.

Pipeline, in the camera frame (points in metres):

1. voxel-downsample the cloud; normals by PCA over the k nearest neighbours, turned towards the
   camera; a boundary vector per point (the offset of its neighbours' centroid in the tangent
   plane), which stands in for the normal of an unseen wall below a visible edge;
2. find the dominant plane (RANSAC, refitted by least squares on its inliers); when the rest of the cloud lies on the camera's side of it,
   it is the support (table) and seeds are drawn from the other points only, while the collision
   filter still sees every point;
3. seeds spread over the cloud (one per ``seed_spacing`` cell); at each, GPG-style frames: approach = -normal, closing
   axes from a vote of the neighbours' normals and edge vectors (weighted by nearness to the seed:
   the seed's own object's face directions and their perpendiculars), fingertips ``depths`` past
   the surface;
4. per candidate: the points between the finger pads that form one run along the closing axis
   with the seed (a neighbour beyond a gap is not part of the object) give its extent (the grasp
   is re-centred on it; width = extent + 2 margins, within the 70 mm stroke) and the two contact
   patches; each patch's quality is how far its normals sit inside the friction cone (half-angle
   atan(mu)) around the closing axis, mapped to [0, 1]; the score is the geometric mean of both
   sides times a contact-support factor;
5. near-duplicate contact grasps (neighbouring seeds re-centre onto the same one) are merged, the
   best ``max_contacts`` kept and each centred along the pads' height axis on the object's extent
   (when it is shorter than ``centre_window``); one *family* per contact centre and closing axis
   (NMS at ``nms_translation`` / ``nms_rotation``): the approach turned about the closing axis by
   every ``tilts`` angle (0 to +-70 deg in 5 deg steps, counted from the support's downward
   normal: pitches from the vertical), same contacts, more ways for the arm to reach (at the edge
   of the workspace only a 5-15 deg window of pitches both reaches and clears the neighbours);
6. a model-free collision filter of every family at every turn at once (a turn about the closing
   axis keeps each gripper point at its distance from the grasp centre, so one neighbourhood
   serves all turns): no cloud point inside either finger or the palm (PiPER geometry from
   ``gpdap.kinematics.model``; each finger's slab from the grasp width out to the approach's
   opening, ``approach_opening`` wider, where the executor holds them until they close), and no
   finger or palm corner below the support plane (the table is solid, though only its surface is
   seen; its own points are left to this rule). Each free
   turn is a grasp, scored by its contact quality scaled down by up to ``view_weight`` the further
   the approach is from the camera's line of sight (what the fingers pass was seen); the best
   ``max_grasps``, sorted by score.

Pass the table plane with ``detect(..., support=plane_in_camera(T_base_cam))`` when the cloud
was cropped above the table, so the filter still keeps the fingers out of it.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from gpdap.errors import ConfigError
from gpdap.kinematics.model import GRIPPER_STROKE
from gpdap.perception.grasps import GraspGroup


@dataclass(frozen=True, kw_only=True)
class AntipodalConfig:
    voxel_size: float = 0.005  # [m] downsampling grid
    collision_voxel: float = 0.008  # [m] grid of the cloud the collision filter checks
    normal_k: int = 12  # neighbours for PCA normals
    num_seeds: int = 96
    seed_spacing: float = 0.01  # [m] at most one seed per cell of this size
    n_angles: int = 6  # closing axes per seed: two voted directions, their perpendiculars, then evenly spread
    vote_radius: float = 0.02  # [m] neighbours' votes for the closing axes fall off as exp(-(r / this)^2)
    depths: tuple[float, ...] = (0.01, 0.02, 0.03)  # [m] fingertips past the surface
    # [rad] the approach turned about the closing axis (same contacts; variants for reach), from
    # the support's downward normal when there is one; 5 deg steps to 70 deg either way: at the
    # edge of the workspace the pitches that reach and clear the neighbours span 5-15 deg
    tilts: tuple[float, ...] = tuple(np.deg2rad([0.0] + [s * k for k in range(5, 71, 5) for s in (-1.0, 1.0)]))
    # families centred halfway up a tall object get a copy centred on its top, fingertips this far
    # past it (0: none), when the top is more than raised_min above; searched within raised_span
    raised_depth: float = 0.02  # [m]
    raised_min: float = 0.012  # [m]
    raised_span: float = 0.12  # [m]
    raised_weight: float = 0.95  # score factor of the copy
    view_weight: float = 0.2  # score share lost by an approach at 90 deg to the camera's line of sight
    friction: float = 0.6  # mu; cone half-angle atan(mu)
    margin: float = 0.008  # [m] finger clearance on each side of the object
    # [m] the executor approaches with the gripper this much wider than the grasp width (gpdap.trial.
    # approach_opening), then closes: the collision filter clears the fingers' whole slab, from the
    # grasp width out to that opening (within the stroke)
    approach_opening: float = 0.02
    stroke: float = GRIPPER_STROKE  # [m] maximum opening
    finger_thickness: float = 0.012  # [m] along closing
    finger_height: float = 0.022  # [m] pad extent along the grasp's height axis
    pad_length: float = 0.05  # [m] contact pad, ending at the fingertip
    finger_length: float = 0.075  # [m] fingertip to palm
    palm_size: tuple[float, float, float] = (0.09, 0.11, 0.06)  # [m] along approach, closing, height
    min_points: int = 6  # points between the pads
    surface_tol: float = 0.001  # [m] cloud points this close inside a finger or palm surface do not count
    centre_window: float = 0.07  # [m] objects shorter than this along the pads' height axis get centred grasps
    gap_bin: float = 0.004  # [m] two empty cells of this size along the closing axis end the object
    support_plane: bool = True
    plane_tol: float = 0.004  # [m]
    nms_translation: float = 0.01  # [m] contacts closer than this, with closing axes within
    nms_rotation: float = np.deg2rad(8.0)  # [rad] this angle, give the same family of turned approaches
    max_grasps: int = 1200  # the output, best first: ~29 turns per family, so 400 held only ~14 families
    dedup_translation: float = 0.006  # [m] candidates in one cell of this size
    dedup_rotation: float = np.deg2rad(12.0)  # [rad] and of this angle (approach, closing) are one
    max_contacts: int = 200  # contact grasps (before turning) kept after de-duplication, best first
    seed: int = 0

    def __post_init__(self):
        if not 0 < self.voxel_size < 0.05:
            raise ConfigError(f"voxel_size must be in (0, 0.05) m, got {self.voxel_size}")
        if (self.num_seeds < 1 or self.n_angles < 1 or self.max_grasps < 1 or self.max_contacts < 1
                or self.normal_k < 3):
            raise ConfigError("num_seeds, n_angles, max_grasps, max_contacts must be >= 1 and normal_k >= 3")
        if not self.tilts or max(abs(t) for t in self.tilts) >= np.pi / 2:
            raise ConfigError(f"tilts must be non-empty, each in (-pi/2, pi/2) rad, got {self.tilts}")
        if not self.depths or min(self.depths) <= 0 or max(self.depths) >= self.pad_length:
            raise ConfigError(f"depths must be in (0, pad_length={self.pad_length}) m, got {self.depths}")
        if not 0 <= self.raised_depth < self.pad_length or self.raised_min < 0 or self.raised_span <= 0:
            raise ConfigError(f"raised_depth must be in [0, pad_length={self.pad_length}) m, raised_min >= 0 and "
                              f"raised_span > 0, got {self.raised_depth}, {self.raised_min}, {self.raised_span}")
        if not 0 < self.stroke <= GRIPPER_STROKE + 1e-9:
            raise ConfigError(f"stroke must be in (0, {GRIPPER_STROKE}] m, got {self.stroke}")
        if self.approach_opening < 0:
            raise ConfigError(f"approach_opening must be >= 0, got {self.approach_opening}")
        if self.friction <= 0:
            raise ConfigError(f"friction must be > 0, got {self.friction}")


def plane_in_camera(T_base_cam: np.ndarray, normal_base=(0.0, 0.0, 1.0), offset_base: float = 0.0):
    """A base-frame plane ``n . p + o = 0`` (default the table top z = 0) as (normal, offset) in the
    camera frame, for :meth:`AntipodalDetector.detect`'s ``support``."""
    T = np.asarray(T_base_cam, dtype=np.float64)
    n_b = np.asarray(normal_base, dtype=np.float64)
    n_c = T[:3, :3].T @ n_b
    return n_c, float(n_b @ T[:3, 3] + offset_base)


def voxel_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """(N, 3) -> (M, 3): the centroid of the points in each occupied voxel."""
    ijk = np.floor(points / voxel).astype(np.int64)
    ijk -= ijk.min(axis=0)
    dims = ijk.max(axis=0) + 1
    key = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    _, inv, counts = np.unique(key, return_inverse=True, return_counts=True)
    out = np.stack([np.bincount(inv, points[:, k], counts.size) for k in range(3)], axis=1)
    return out / counts[:, None]


def estimate_normals(points: np.ndarray, tree: cKDTree, k: int, query: np.ndarray | None = None,
                     viewpoint=np.zeros(3)):
    """PCA normals turned towards ``viewpoint`` and boundary vectors of ``points[query]``. Both (Q, 3).

    A boundary vector points out of the surface's edge, in the tangent plane, with a length in
    [0, 1] saying how clearly the point is an edge (0 inside a surface)."""
    q = points if query is None else points[query]
    k = min(k, points.shape[0])
    _, nn = tree.query(q, k=k)
    nb = points[nn]  # (Q, k, 3)
    centroid = nb.mean(axis=1)
    d = nb - centroid[:, None, :]
    cov = np.einsum("mki,mkj->mij", d, d) / k
    _, vecs = np.linalg.eigh(cov)
    n = vecs[:, :, 0]
    n *= np.where(np.sum(n * (viewpoint - q), axis=1) < 0, -1.0, 1.0)[:, None]
    off = q - centroid
    off -= np.sum(off * n, axis=1, keepdims=True) * n  # in the tangent plane
    rms = np.sqrt(np.mean(np.sum(d * d, axis=2), axis=1)) + 1e-12
    strength = np.clip((np.linalg.norm(off, axis=1) / rms - 0.15) / 0.25, 0.0, 1.0)
    b = off / (np.linalg.norm(off, axis=1, keepdims=True) + 1e-12) * strength[:, None]
    return n, b


def support_plane_mask(points: np.ndarray, rng: np.random.Generator, tol: float, iters: int = 64):
    """(inliers (M,) bool, (unit normal n, offset o)) of the dominant plane when the other points lie
    on the camera's side of it (``n . p + o > 0`` there); else (no inliers, None)."""
    m = points.shape[0]
    none = np.zeros(m, dtype=bool), None
    if m < 30:
        return none
    tri = points[rng.integers(0, m, size=(iters, 3))]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    ok = np.linalg.norm(nrm, axis=1) > 1e-9
    if not ok.any():
        return none
    nrm = nrm[ok] / np.linalg.norm(nrm[ok], axis=1, keepdims=True)
    off = -np.sum(nrm * tri[ok, 0], axis=1)
    sub = points[rng.choice(m, size=min(m, 1500), replace=False)]
    best = int(np.argmax(np.sum(np.abs(sub @ nrm.T + off) < tol, axis=0)))  # hypotheses scored on a subsample
    n_, o_ = nrm[best], off[best]
    for _ in range(2):  # least-squares refit on the inliers (the approach turns count from this normal)
        inl = np.abs(points @ n_ + o_) < tol
        if inl.sum() < 3:
            return none
        q = points[inl][:: max(1, int(inl.sum()) // 2000)]
        cen = q.mean(axis=0)
        n_ = np.linalg.svd(q - cen, full_matrices=False)[2][2]
        o_ = -float(n_ @ cen)
    dist = points @ n_ + o_  # (M,)
    inl = np.abs(dist) < tol
    if inl.sum() < 0.2 * m:
        return none
    dcam = o_  # signed distance of the camera (origin) to the plane
    others = dist[~inl]
    if others.size and np.mean(np.sign(others) == np.sign(dcam)) < 0.9:
        return none
    sgn = 1.0 if dcam > 0 else -1.0
    return inl, (n_ * sgn, o_ * sgn)


class AntipodalDetector:
    """The default :class:`~gpdap.perception.grasps.GraspDetector`: CPU only, seedable."""

    def __init__(self, config: AntipodalConfig | None = None):
        self.config = config or AntipodalConfig()
        self._rng = np.random.default_rng(self.config.seed)
        self._plane = None  # (normal, offset) of the support plane found in the last cloud

    def detect(self, points_cam: np.ndarray, colors: np.ndarray | None = None, *,
               support: tuple[np.ndarray, float] | None = None) -> GraspGroup:
        """Grasps (camera frame, best first) on a cloud (N, 3) [m] in the camera's optical frame.
        ``support``: the table plane (normal, offset) in the camera frame, when known (see
        :func:`plane_in_camera`); else it is searched for in the cloud."""
        cfg = self.config
        pts = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
        pts = pts[np.isfinite(pts).all(axis=1) & (pts[:, 2] > 0)] if pts.size else pts
        if pts.shape[0] < cfg.min_points * 2:
            return GraspGroup()
        P = voxel_downsample(pts, cfg.voxel_size)  # (M, 3)
        tree = cKDTree(P)
        if support is not None:
            n, o = np.asarray(support[0], dtype=np.float64), float(support[1])
            n, o = (n, o) if o > 0 else (-n, -o)  # positive on the camera's side
            self._plane = (n, o)
            plane = np.abs(P @ n + o) < cfg.plane_tol
        elif cfg.support_plane:
            plane, self._plane = support_plane_mask(P, self._rng, cfg.plane_tol)
        else:
            plane, self._plane = np.zeros(len(P), bool), None
        rest = np.flatnonzero(~plane)
        if rest.size < cfg.min_points:
            return GraspGroup()
        # the collision filter's coarser cloud; the support's own points are left to the plane
        # rule (fingers and palm above the plane), which is the stronger test
        Pc = voxel_downsample(P if self._plane is None else P[rest], cfg.collision_voxel)
        tree_c = cKDTree(Pc)
        # contacts come from the points off the support plane; collisions see every point
        normals, bvec = estimate_normals(P, tree, cfg.normal_k, rest)
        Q = P[rest]
        seeds = _spread_seeds(Q, np.arange(rest.size), cfg.seed_spacing, cfg.num_seeds, self._rng)
        return self._evaluate(Q, normals, bvec, cKDTree(Q), seeds, Pc, tree_c)

    def collision_free(self, points_cam: np.ndarray, grasps: GraspGroup) -> np.ndarray:
        """(N,) bool: which grasps (camera frame) have no cloud point inside a finger or the palm.
        The support-plane rule applies with the plane found by the last :meth:`detect`."""
        pts = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
        Pc = voxel_downsample(pts, self.config.collision_voxel)
        return self._collision_free(Pc, cKDTree(Pc), grasps.rotations, grasps.translations, grasps.widths,
                                    grasps.depths)

    # --- candidates -------------------------------------------------------------------------------
    def _evaluate(self, P, normals, bvec, tree, seeds, Pc, tree_c) -> GraspGroup:
        cfg = self.config
        # points that can touch a pad: within the pads' reach of the seed
        reach = np.sqrt((cfg.stroke / 2) ** 2 + (cfg.finger_height / 2) ** 2 + (cfg.pad_length - min(cfg.depths)) ** 2)
        nn, valid = _padded_ball(tree, P[seeds], reach)  # (S, K)
        p0 = P[seeds]  # (S, 3)
        a = -normals[seeds]  # approach (S, 3)
        t1 = np.cross(a, np.where(np.abs(a[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
        t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
        t2 = np.cross(a, t1)
        B = np.stack([a, t1, t2], axis=2)  # (S, 3, 3)
        # polar coordinates about the approach: closing c = cos t1 + sin t2, height h = cos t2 - sin t1
        x, u, v = np.moveaxis(np.matmul(P[nn] - p0[:, None, :], B), 2, 0)  # (S, K) each
        _, nu, nv = np.moveaxis(np.matmul(normals[nn], B), 2, 0)
        _, bu, bv = np.moveaxis(np.matmul(bvec[nn], B), 2, 0)
        near = valid * np.exp(-(x * x + u * u + v * v) / cfg.vote_radius ** 2)  # the seed's own object votes most
        ang = _closing_angles(nu, nv, bu, bv, near, cfg.n_angles)  # (S, A)
        ca, sa = np.cos(ang), np.sin(ang)
        A = ang.shape[1]
        lo, hi = min(cfg.depths) - cfg.pad_length, max(cfg.depths)
        py = ca[:, :, None] * u[:, None, :] + sa[:, :, None] * v[:, None, :]  # (S, A, K) along closing
        pz = ca[:, :, None] * v[:, None, :] - sa[:, :, None] * u[:, None, :]  # (S, A, K) along height
        inside = ((valid & (x >= lo) & (x <= hi))[:, None, :] & (np.abs(pz) <= cfg.finger_height / 2)
                  & (np.abs(py) <= cfg.stroke / 2))
        s_, pa, k_ = np.nonzero(inside)  # ordered by candidate (seed, angle)
        y_, z_, x_ = py[s_, pa, k_], pz[s_, pa, k_], x[s_, k_]
        cs, ss = ca[s_, pa], sa[s_, pa]
        align = np.maximum(np.abs(cs * nu[s_, k_] + ss * nv[s_, k_]), np.abs(cs * bu[s_, k_] + ss * bv[s_, k_]))
        cand = s_ * A + pa
        m = _object_run(cand, y_, cfg.stroke, cfg.gap_bin)  # the seed's object along the closing axis
        cand, y_, z_, x_, align = cand[m], y_[m], z_[m], x_[m], align[m]
        parts = []  # per depth: the contact grasps (tilt 0)
        for d in cfg.depths:
            m = (x_ >= d - cfg.pad_length) & (x_ <= d)
            if not m.any():
                continue
            ids, score, width, yc = self._contacts(cand[m], y_[m], z_[m], align[m], d)
            if ids.size == 0:
                continue
            si, ai = ids // A, ids % A
            c = ca[si, ai, None] * t1[si] + sa[si, ai, None] * t2[si]
            h = ca[si, ai, None] * t2[si] - sa[si, ai, None] * t1[si]
            parts.append((score, width, np.full(ids.size, d), a[si], c, h, p0[si] + yc[:, None] * c))
        if not parts:
            return GraspGroup()
        score, width, depth, a0, c, h, t = (np.concatenate(z) for z in zip(*parts))
        # near-duplicates (neighbouring seeds re-centre onto the same grasp) are merged, the best
        # ``max_contacts`` kept, then one family per contact centre and closing axis (NMS)
        keep = _dedup_parts(score, t, a0, c, cfg.dedup_translation, cfg.dedup_rotation)[: cfg.max_contacts]
        t = t.copy()
        t[keep] = self._centre_along_height(P, tree, t[keep], a0[keep], c[keep], h[keep], width[keep], depth[keep])
        keep = keep[_family_nms(t[keep], c[keep], cfg.nms_translation, cfg.nms_rotation)]
        score, width, depth, a0, c, t = score[keep], width[keep], depth[keep], a0[keep], c[keep], t[keep]
        # GPG-style variants: the approach turned about the closing axis keeps the same contacts
        # (ways for the arm to reach). The turns are counted from the support's downward normal
        # when there is one (pitches from the vertical), else from the contact's own approach
        u = a0
        if self._plane is not None:
            down = -self._plane[0]
            proj = down[None, :] - (c @ down)[:, None] * c
            ok = np.linalg.norm(proj, axis=1) > 0.5  # the closing axis within 60 deg of the support
            u = np.where(ok[:, None], proj / np.maximum(np.linalg.norm(proj, axis=1, keepdims=True), 1e-12), a0)
        if self._plane is not None and cfg.raised_depth > 0:
            score, width, depth, u, c, t = self._raised_families(P, tree, score, width, depth, u, c, t)
        hu = np.cross(u, c)
        phi = np.asarray(cfg.tilts, dtype=np.float64)
        free = self._collision_free_turns(Pc, tree_c, u, c, hu, t, width, depth, phi)  # (F, T)
        f, k = np.nonzero(free)
        cp, sp = np.cos(phi)[k, None], np.sin(phi)[k, None]
        a_t = cp * u[f] + sp * hu[f]
        h_t = cp * hu[f] - sp * u[f]
        # approaches along the camera's line of sight are preferred (what the fingers pass was seen)
        ray = t[f] / np.linalg.norm(t[f], axis=1, keepdims=True)
        view = np.clip(np.sum(a_t * ray, axis=1), 0.0, 1.0)
        g = GraspGroup.from_parts(score[f] * (1.0 - cfg.view_weight * (1.0 - view)), width[f],
                                  np.stack([a_t, c[f], h_t], axis=2), t[f], heights=cfg.finger_height,
                                  depths=depth[f])
        return g.sort()[: cfg.max_grasps]

    def _contacts(self, cd, yd, zd, ad, d):
        """Contact analysis of the pad-zone points, grouped by candidate id ``cd`` (sorted)."""
        cfg = self.config
        starts = np.flatnonzero(np.r_[True, cd[1:] != cd[:-1]])
        ids = cd[starts]
        npts = np.diff(np.r_[starts, cd.size])
        ymax = np.maximum.reduceat(yd, starts)
        ymin = np.minimum.reduceat(yd, starts)
        width = ymax - ymin + 2 * cfg.margin
        seg = np.repeat(np.arange(ids.size), npts)
        cos_cone = np.cos(np.arctan(cfg.friction))
        slab = 0.6 * cfg.voxel_size
        q = np.ones(ids.size)
        support = np.ones(ids.size)
        for sign, edge in ((1.0, ymax), (-1.0, ymin)):
            patch = sign * (yd - edge[seg]) >= -slab  # the points a pad touches first
            cnt = np.maximum(np.bincount(seg[patch], minlength=ids.size), 1)
            mean_align = np.bincount(seg[patch], ad[patch], minlength=ids.size) / cnt
            q *= np.clip((mean_align - cos_cone) / (1.0 - cos_cone), 0.0, 1.0)  # inside the friction cone
            zp = np.where(patch, zd, np.nan)
            zs = np.nan_to_num(np.fmax.reduceat(zp, starts) - np.fmin.reduceat(zp, starts))
            support = np.minimum(support, np.clip(zs / (0.5 * cfg.finger_height), 0.0, 1.0))
        score = np.sqrt(q) * (0.5 + 0.5 * support) * (0.85 + 0.15 * d / max(cfg.depths))
        ok = (npts >= cfg.min_points) & (width <= cfg.stroke) & (score > 0)
        return ids[ok], score[ok], width[ok], ((ymin + ymax) / 2)[ok]

    def _open_half(self, width):
        """Half the approach's opening for grasp widths ``width`` (C,) [m]."""
        return np.minimum(self.config.stroke, np.asarray(width) + self.config.approach_opening) / 2

    def _collision_free(self, P, tree, R, t, width, depth):
        """(C,) bool: no cloud point inside a finger or the palm, and neither below the support plane.

        Grasp-frame geometry (x approach, y closing, z height, origin t): fingers span x in
        (depth - finger_length, depth), |y| in (width/2, o/2 + finger_thickness) with o the approach's
        opening (``width + approach_opening``, within the stroke: where the fingers stand until they
        close), |z| < finger_height/2; the palm is the ``palm_size`` box behind the fingers."""
        cfg = self.config
        if len(t) == 0:
            return np.zeros(0, dtype=bool)
        eps = cfg.surface_tol  # [m] points this close to a surface do not count
        pa, pc, ph = cfg.palm_size
        d = depth[:, None]
        root = d - cfg.finger_length  # where the fingers meet the palm
        back = root - pa
        mid = (back + d) / 2  # (C, 1) the gripper volume's centre along approach
        r = float(np.sqrt(((cfg.finger_length + pa) / 2) ** 2 + (pc / 2) ** 2 + (ph / 2) ** 2))
        nn, valid = _padded_ball(tree, t + mid * R[:, :, 0], r)
        x, y, z = np.moveaxis(np.matmul(P[nn] - t[:, None, :], R), 2, 0)  # (C, K) in the grasp frame
        yy, z = np.abs(y), np.abs(z)
        hw = (width / 2)[:, None]
        ho = self._open_half(width)[:, None]
        finger = ((x > root) & (x < d - eps) & (z < cfg.finger_height / 2 - eps)
                  & (yy > hw + eps) & (yy < ho + cfg.finger_thickness))
        palm = (x <= root) & (x > back + eps) & (yy < pc / 2 - eps) & (z < ph / 2 - eps)
        free = ~np.any((finger | palm) & valid, axis=1)
        if self._plane is not None:  # the support is solid: fingers and palm stay above it
            n, o = self._plane
            unit = np.array([[cy, cz] for cy in (-1.0, 1.0) for cz in (-1.0, 1.0)])  # (4, 2)
            C = len(t)
            fy = (self._open_half(width) + cfg.finger_thickness)[:, None] * unit[None, :, 0]
            fz = np.broadcast_to(cfg.finger_height / 2 * unit[None, :, 1], (C, 4))
            py, pz = np.broadcast_to(pc / 2 * unit[:, 0], (C, 4)), np.broadcast_to(ph / 2 * unit[:, 1], (C, 4))
            lx = np.concatenate([np.repeat(root, 4, 1), np.repeat(d, 4, 1),  # finger corners, then palm
                                 np.repeat(back, 4, 1), np.repeat(root, 4, 1)], 1)
            ly = np.concatenate([fy, fy, py, py], 1)
            lz = np.concatenate([fz, fz, pz, pz], 1)
            corners = t[:, None, :] + np.einsum("cij,ckj->cki", R, np.stack([lx, ly, lz], axis=2))  # (C, 16, 3)
            free &= np.all(corners @ n + o > 0.002, axis=1)
        return free


    def _raised_families(self, P, tree, score, width, depth, u, c, t):
        """The families plus, for each whose object rises more than ``raised_min`` above its
        centre (along the support's normal, between the pads), a copy centred on the object's top
        with the fingertips ``raised_depth`` past it, scored ``raised_weight`` times the original.
        A contact on a side face gives a family centred halfway up the object, whose near-vertical
        turns put the palm down among the neighbours; the same faces closed on near the top keep
        it above them (at the edge of the reach also the pose IK reaches at a steeper pitch)."""
        cfg = self.config
        n, o = self._plane
        F = len(t)
        if F == 0:
            return score, width, depth, u, c, t
        hz = np.cross(c, n)  # (F, 3) horizontal, across the pads' height
        hz /= np.maximum(np.linalg.norm(hz, axis=1, keepdims=True), 1e-12)
        span = cfg.raised_span
        r = float(np.sqrt((cfg.stroke / 2) ** 2 + (cfg.finger_height / 2) ** 2 + (span / 2) ** 2))
        nn, valid = _padded_ball(tree, t + 0.5 * span * n, r)
        d = P[nn] - t[:, None, :]  # (F, K, 3)
        up = d @ n  # (F, K) above the centre
        between = (valid & (np.abs(np.einsum("fkj,fj->fk", d, c)) <= (width / 2 - cfg.margin)[:, None])
                   & (np.abs(np.einsum("fkj,fj->fk", d, hz)) <= cfg.finger_height / 2) & (up >= 0))
        rise = np.max(np.where(between, up, 0.0), axis=1)  # (F,)
        m = rise > cfg.raised_min
        if not m.any():
            return score, width, depth, u, c, t
        return (np.r_[score, cfg.raised_weight * score[m]], np.r_[width, width[m]],
                np.r_[depth, np.full(int(m.sum()), cfg.raised_depth)], np.r_[u, u[m]], np.r_[c, c[m]],
                np.r_[t, t[m] + rise[m, None] * n])

    def _centre_along_height(self, P, tree, t, a, c, h, width, depth):
        """Grasp centres (G, 3) moved along the height axis ``h`` to the middle of the object
        between the pads (the run of points along h that holds the centre, within the depth
        range and the opening; a gap of two empty ``gap_bin`` cells ends it), where that run is
        shorter than ``centre_window``: the pads then sit in the middle of the faces they
        close on, with the most clearance on both sides. Longer objects keep their centre."""
        cfg = self.config
        G = len(t)
        if G == 0 or cfg.centre_window <= 0:
            return t
        zwin = cfg.centre_window  # the run may lie to one side of the centre
        lo_x = depth - cfg.pad_length
        r = float(np.sqrt(zwin ** 2 + (cfg.stroke / 2) ** 2 + cfg.pad_length ** 2))
        nn, valid = _padded_ball(tree, t, r)
        d = P[nn] - t[:, None, :]  # (G, K, 3)
        x = np.einsum("gkj,gj->gk", d, a)
        y = np.einsum("gkj,gj->gk", d, c)
        z = np.einsum("gkj,gj->gk", d, h)
        m = valid & (x >= lo_x[:, None]) & (x <= depth[:, None]) & (np.abs(y) <= (width / 2)[:, None]) & (np.abs(z) <= zwin)
        nb = int(np.ceil(zwin / cfg.gap_bin))
        nbins = 2 * nb + 1
        gi, ki = np.nonzero(m)
        bi = np.clip(np.rint(z[gi, ki] / cfg.gap_bin).astype(np.int64) + nb, 0, nbins - 1)
        occ = np.zeros(G * nbins, dtype=bool)
        occ[gi * nbins + bi] = True
        occ = occ.reshape(G, nbins)
        gap = np.zeros((G, nbins + 1), dtype=bool)  # gap[:, j]: bins j and j + 1 empty
        gap[:, :-2] = ~occ[:, :-1] & ~occ[:, 1:]
        gap[:, -2:] = True
        hi = nb + np.argmax(gap[:, nb:], axis=1) - 1
        left = gap[:, : nb - 1][:, ::-1]
        lo = np.where(left.any(axis=1), nb - np.argmax(left, axis=1), -1)
        # a run that reaches the window's edge is a longer object: leave it
        ok = occ[:, nb] & (lo > 0) & (hi < nbins - 1) & ((hi - lo) * cfg.gap_bin <= cfg.centre_window)
        run = (bi >= lo[gi]) & (bi <= hi[gi])
        zz = z[gi, ki]
        zmax = np.full(G, -np.inf)
        zmin = np.full(G, np.inf)
        np.maximum.at(zmax, gi[run], zz[run])
        np.minimum.at(zmin, gi[run], zz[run])
        shift = np.where(ok & np.isfinite(zmax) & np.isfinite(zmin), (zmax + zmin) / 2, 0.0)
        return t + shift[:, None] * h

    def _collision_free_turns(self, P, tree, u, c, hu, t, width, depth, phi):
        """(F, T) bool: for each contact family (reference approach ``u``, closing ``c``, ``hu`` =
        u x c, centre ``t``; (F, 3) each) and each turn ``phi`` (T,) [rad] of the approach about
        the closing axis, no point of ``P`` inside a finger or the palm (see :meth:`_collision_free`)
        and, with a support plane, no finger or palm corner below it.

        A turn about the closing axis through t keeps every gripper point at its distance from t,
        so one ball of neighbours serves all turns; only the points that some turn can put inside
        (by their offset along the closing axis and their distance from it) are rotated."""
        cfg = self.config
        F, T = len(t), len(phi)
        if F == 0:
            return np.zeros((0, T), dtype=bool)
        eps = cfg.surface_tol  # [m] points this close to a surface do not count
        pa, pc, ph = cfg.palm_size
        fh, ft = cfg.finger_height / 2, cfg.finger_thickness
        root = depth - cfg.finger_length  # (F,) where the fingers meet the palm (< 0)
        back = root - pa
        hw, ho = width / 2, self._open_half(width)  # the slab from the grasp width out to the approach's opening
        r_finger = np.sqrt(np.maximum(root ** 2, depth ** 2) + fh ** 2)  # (F,) fingers' reach from t
        r_palm = np.sqrt(back ** 2 + (ph / 2) ** 2 + (pc / 2) ** 2)  # (F,) the palm's
        free = np.ones((F, T), dtype=bool)
        cp, sp = np.cos(phi).astype(np.float32), np.sin(phi).astype(np.float32)
        nn, valid = _padded_ball(tree, t, float(r_palm.max()))
        if valid.any():
            d = P[nn] - t[:, None, :]  # (F, K, 3)
            y = np.abs(np.einsum("fkj,fj->fk", d, c))
            x0 = np.einsum("fkj,fj->fk", d, u)
            z0 = np.einsum("fkj,fj->fk", d, hu)
            rho = np.hypot(x0, z0)
            in_slab = (y > (hw + eps)[:, None]) & (y < (ho + ft)[:, None])
            near = valid & ((in_slab & (rho < r_finger[:, None]))
                            | ((y < pc / 2) & (rho > -root[:, None] - eps) & (rho < r_palm[:, None])))
            fe, ke = np.nonzero(near)
            if fe.size:
                xe, ze = x0[fe, ke].astype(np.float32)[:, None], z0[fe, ke].astype(np.float32)[:, None]
                x = xe * cp + ze * sp  # (E, T) along each turned approach
                z = np.abs(ze * cp - xe * sp)  # along each turned height axis
                rf, df, bf = root[fe, None], depth[fe, None], back[fe, None]
                finger = in_slab[fe, ke][:, None] & (x > rf) & (x < df - eps) & (z < fh - eps)
                palm = (y[fe, ke] < pc / 2 - eps)[:, None] & (x <= rf) & (x > bf + eps) & (z < ph / 2 - eps)
                ee, te = np.nonzero(finger | palm)
                free.ravel()[fe[ee] * T + te] = False
        if self._plane is not None:  # the support is solid: fingers and palm stay above it
            n, o = self._plane
            unit = np.array([[cy, cz] for cy in (-1.0, 1.0) for cz in (-1.0, 1.0)])  # (4, 2)
            fy = (ho + ft)[:, None] * unit[None, :, 0]  # (F, 4)
            fz = np.broadcast_to(fh * unit[None, :, 1], (F, 4))
            py, pz = np.broadcast_to(pc / 2 * unit[:, 0], (F, 4)), np.broadcast_to(ph / 2 * unit[:, 1], (F, 4))
            rep = lambda v: np.repeat(v[:, None], 4, 1)  # noqa: E731
            lx = np.concatenate([rep(root), rep(depth), rep(back), rep(root)], 1)  # (F, 16): fingers, palm
            ly = np.concatenate([fy, fy, py, py], 1)
            lz = np.concatenate([fz, fz, pz, pz], 1)
            nu, nh = u @ n, hu @ n  # (F,)
            na = np.cos(phi)[None, :] * nu[:, None] + np.sin(phi)[None, :] * nh[:, None]  # n . turned approach
            nz = np.cos(phi)[None, :] * nh[:, None] - np.sin(phi)[None, :] * nu[:, None]  # n . turned height
            height = ((t @ n + o)[:, None, None] + lx[:, None, :] * na[:, :, None]
                      + (ly * (c @ n)[:, None])[:, None, :] + lz[:, None, :] * nz[:, :, None])  # (F, T, 16)
            free &= np.all(height > 0.002, axis=2)
        return free


def _object_run(cd: np.ndarray, yd: np.ndarray, stroke: float, cell: float) -> np.ndarray:
    """(E,) bool over pad-zone points grouped by candidate ``cd`` (sorted), at ``yd`` along the
    closing axis from the seed: the run of points that holds the seed (y = 0). A gap of two empty
    ``cell`` cells ends it, so a neighbour within the stroke is not part of the object (whether a
    finger fits into the gap is the collision filter's call)."""
    if cd.size == 0:
        return np.zeros(0, dtype=bool)
    starts = np.flatnonzero(np.r_[True, cd[1:] != cd[:-1]])
    nb = int(np.ceil(stroke / 2 / cell))
    nbins = 2 * nb + 1
    seg = np.repeat(np.arange(starts.size), np.diff(np.r_[starts, cd.size]))
    bi = np.clip(np.rint(yd / cell).astype(np.int64) + nb, 0, nbins - 1)
    occ = np.zeros(starts.size * nbins, dtype=bool)
    occ[seg * nbins + bi] = True
    occ = occ.reshape(-1, nbins)
    gap = np.zeros((starts.size, nbins + 1), dtype=bool)  # gap[:, j]: bins j and j + 1 empty
    gap[:, :-2] = ~occ[:, :-1] & ~occ[:, 1:]
    gap[:, -2:] = True  # beyond the stroke
    hi = nb + np.argmax(gap[:, nb:], axis=1) - 1  # last bin of the run
    left = gap[:, : nb - 1][:, ::-1]  # gap at j = nb - 2, nb - 3, ...
    lo = np.where(left.any(axis=1), nb - np.argmax(left, axis=1), 0)  # first bin of the run
    return (bi >= lo[seg]) & (bi <= hi[seg])


def _family_nms(t: np.ndarray, c: np.ndarray, translation: float, angle: float) -> np.ndarray:
    """Indices (into t, c given best first) of the contacts kept by greedy NMS on the centre
    (within ``translation`` [m]) and the sign-free closing axis (within ``angle`` [rad]): such
    contacts give the same family of approaches turned about the closing axis."""
    n = len(t)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    d2 = np.sum((t[:, None, :] - t[None, :, :]) ** 2, axis=2)
    near = (d2 <= translation ** 2) & (np.abs(c @ c.T) >= np.cos(angle))
    suppressed = np.zeros(n, dtype=bool)
    keep = []
    for i in range(n):
        if not suppressed[i]:
            keep.append(i)
            suppressed |= near[i]
    return np.asarray(keep, dtype=np.int64)


def _closing_angles(nu, nv, bu, bv, weight, n_angles: int, bins: int = 36) -> np.ndarray:
    """(S, n_angles) closing-axis angles [rad] in each seed's tangent frame.

    The neighbours' normals and edge vectors, projected on the tangent plane, vote in a histogram
    of directions modulo 180 deg, each vote scaled by the neighbour's ``weight`` (S, K) (0 for
    padding); the closing axes are the strongest direction, the next peak at least 30 deg away,
    each with its perpendicular, then evenly spread angles."""
    S = nu.shape[0]
    cu, cv = np.concatenate([nu, bu], axis=1), np.concatenate([nv, bv], axis=1)  # (S, 2K)
    w = np.hypot(cu, cv)
    si, ki = np.nonzero((w > 0.2) & np.tile(weight > 0.05, 2))  # only clear votes
    w = w * np.tile(weight, 2)
    th = np.mod(np.arctan2(cv[si, ki], cu[si, ki]), np.pi)
    b = np.minimum((th / np.pi * bins).astype(np.int64), bins - 1)
    hist = np.bincount(si * bins + b, w[si, ki], S * bins).reshape(S, bins)
    hist = hist + 0.5 * (np.roll(hist, 1, axis=1) + np.roll(hist, -1, axis=1))
    step = np.pi / bins
    p1 = np.argmax(hist, axis=1)
    dist = np.abs((np.arange(bins)[None, :] - p1[:, None] + bins // 2) % bins - bins // 2)
    p2 = np.argmax(np.where(dist * step >= np.deg2rad(30), hist, -1.0), axis=1)
    a1, a2 = (p1 + 0.5) * step, (p2 + 0.5) * step
    cols = [a1, a1 + np.pi / 2, a2, a2 + np.pi / 2]
    extra = max(n_angles - 4, 0)
    cols += [a1 + np.pi * (i + 1) / (extra + 1) for i in range(extra)]
    return np.stack(cols[:max(n_angles, 1)], axis=1)


def _dedup_parts(score, t, a, c, cell: float, angle: float) -> np.ndarray:
    """Indices, best first, of the best of each group of near-identical grasps: same cell of the
    centre ``t`` (N, 3), same direction cells of the approach ``a`` and of the closing axis ``c``
    (sign-free)."""
    if score.size == 0:
        return np.zeros(0, dtype=np.int64)
    order = np.argsort(-score, kind="stable")
    c = c[order]
    c = c * np.sign(c[np.arange(len(c)), np.argmax(np.abs(c), axis=1)])[:, None]  # sign-free closing
    keys = np.concatenate([np.floor(t[order] / cell), np.round(a[order] / angle), np.round(c / angle)],
                          axis=1).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return order[np.sort(first)]


def _spread_seeds(P, candidates, spacing, n, rng):
    """Up to n indices from ``candidates``, at most one per ``spacing`` cell, picked at random."""
    perm = rng.permutation(candidates)
    keys = np.floor(P[perm] / spacing).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    picks = perm[np.sort(first)]
    return picks if picks.size <= n else rng.choice(picks, size=n, replace=False)


def _padded_ball(tree: cKDTree, centres: np.ndarray, r: float):
    """Neighbours within r of each centre as (C, K) indices and a validity mask."""
    lists = tree.query_ball_point(centres, r, return_sorted=False)
    lens = np.fromiter((len(x) for x in lists), dtype=np.int64, count=len(lists))
    K = max(int(lens.max()), 1) if lens.size else 1
    idx = np.zeros((len(lists), K), dtype=np.int64)
    valid = np.arange(K)[None, :] < lens[:, None]
    idx[valid] = np.fromiter(itertools.chain.from_iterable(lists), dtype=np.int64, count=int(lens.sum()))
    return idx, valid

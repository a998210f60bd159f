"""Emitters and next-event estimation: Blender's lights with Cycles' conventions, emissive
triangles, and light selection by power or by each light's estimated irradiance at the point.

Radiance conventions (Cycles 4.5, see CYCLES_NOTES.md and tests/test_lights.py):

- point / spot, power P, radius r: radiance L = P / (4 pi^2 r^2). With soft falloff (Blender's
  default) the light is a Lambertian disk of radius r facing the shading point, so irradiance on
  its axis is P / (4 pi (d^2 + r^2)); without it, a sphere (same L). r = 0: intensity P / (4 pi).
- spot: the point light times smoothstep((cos a - cos(size/2)) / ((1 - cos(size/2)) * blend)),
  a the angle between the spot axis and each sampled ray (from the sampled light point to the
  shading point, not from the centre: a spot of radius r has a penumbra ~asin(r/d) wide); no
  extra cosine factor (measured, CYCLES_NOTES.md); no cone inside a sphere (soft falloff off).
- sun, strength S W/m^2, angular diameter 2a: a cone of radiance S / (pi sin^2 a), irradiance S
  at normal incidence; a = 0 is a delta direction.
- area, power P, area A: one-sided Lambertian, L = P / (pi A), emitting along local -Z; every
  shape, tilted or rotated, measured within 0.1 % of Cycles. Spread < 180 degrees: refused.
- emissive triangles: two-sided, radiance = material emission (colour x strength).

Light selection (``strategy``): "power" picks an emitter by its power everywhere; "uniform" by
count; "local" (the default) picks, at each shading point, among groups -- each analytic light,
and all emissive triangles together -- in proportion to the group's unoccluded irradiance
estimated there (inverse square, the light's and the receiver's cosines, relaxed by the light's
angular size; the sun's irradiance), mixed with the power distribution (``DEFENSIVE``) so that
every light that can contribute keeps a probability of at least a tenth of its power share; the
triangles of the group are then picked by power. Like Cycles' light tree, this stops a bright
far light from taking the samples a near one needs (a floor under an area light and a low sun:
the raw bake's RMSE falls by about a fifth). Up to ``LOCAL_MAX`` analytic lights; beyond, by power.

Every estimate returned is ``L / pdf`` in solid angle including the selection probability, so
the texel estimate (incident diffuse lighting, outgoing = albedo x texel) is
``weight * max(0, n . wi) / pi`` when the shadow ray is clear.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .sampling import (SOLID_ANGLE_MIN, SOLID_ANGLE_NEAR, orthonormal_basis, sample_spherical_triangle,
                       spherical_triangle_area, sample_concentric_disk, sample_discrete, sample_triangle,
                       sample_uniform_cone, to_world)
from .color import LUMA
from .errors import InputError
from .scene import Scene

POINT, SPOT, SUN, AREA, TRIANGLE = range(5)
KIND_OF = {"POINT": POINT, "SPOT": SPOT, "SUN": SUN, "AREA": AREA}
STRATEGIES = ("local", "power", "uniform")
LOCAL_MAX = 64  # analytic lights up to which selection is local (its cost grows with their number)
DEFENSIVE = 0.1  # share of the power distribution in local selection


def smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


@dataclass
class LightSample:
    """wi (N,3) unit direction to the light; dist (N,) distance (inf for suns); weight (N,3)
    L / pdf (0 where the sample is invalid, e.g. behind a one-sided light); pdf (N,) the
    solid-angle pdf including selection, and hittable (N,) True where a bounce ray can also
    find this emitter (emissive triangles), so the estimate must be MIS-weighted; entry (N,)
    the emitter entry each sample is on (analytic lights first)."""

    wi: np.ndarray
    dist: np.ndarray
    weight: np.ndarray
    pdf: np.ndarray
    hittable: np.ndarray
    entry: np.ndarray | None = None


class LightSampler:
    """All emitters of a scene as one discrete distribution (by power, or uniform).

    Entries: the scene's lights, then every emissive triangle. Per-entry parameters are stored
    as arrays so one call samples a whole batch of shading points.
    """

    def __init__(self, scene: Scene, strategy: str = "local"):
        if strategy not in STRATEGIES:
            raise ValueError(f"unknown light selection {strategy!r}")
        lights = scene.lights
        ext = np.ptp(scene.positions.astype(np.float64), axis=0) if scene.num_triangles else np.ones(3)
        scene_radius = 0.5 * float(np.linalg.norm(ext)) + 1e-6
        kind, power, rad, pos, axis, ex, ey, lum = [], [], [], [], [], [], [], []
        radius, cos_half, smooth_inv, sx, sy, disk, soft, area = [], [], [], [], [], [], [], []
        self.names: list[str] = []
        for light in lights:
            m = np.array(light.matrix, np.float64)
            k = KIND_OF[light.type]
            col = np.array(light.color, np.float64) * light.power
            x_axis = m[:3, 0] / max(np.linalg.norm(m[:3, 0]), 1e-30)
            y_axis = m[:3, 1] / max(np.linalg.norm(m[:3, 1]), 1e-30)
            d = -m[:3, 2] / max(np.linalg.norm(m[:3, 2]), 1e-30)
            r = max(float(light.radius), 0.0)
            L = col / (4 * np.pi)  # point intensity, per r=0
            a = 0.0
            ch, smi, s_x, s_y, dsk = 1.0, 0.0, 0.0, 0.0, False
            if k in (POINT, SPOT):
                if r > 0:
                    L = col / (4 * np.pi ** 2 * r ** 2)
                p_est = float(col @ LUMA)
                if k == SPOT:
                    ch = float(np.cos(light.spot_size / 2))
                    blend = float(light.spot_blend)
                    smi = 1.0 / ((1.0 - ch) * blend) if blend > 0 and ch < 1 else np.inf
            elif k == SUN:
                half = 0.5 * float(light.angle)
                ch = float(np.cos(half))
                L = col / (np.pi * np.sin(half) ** 2) if half > 0 else col  # delta: irradiance S
                p_est = float(col @ LUMA) * np.pi * scene_radius ** 2
            else:  # AREA
                if float(light.spread) < np.pi - 1e-4:
                    # Cycles narrows the emission of a light with spread < 180 degrees (a
                    # soft-box grid); not modelled: a 60 degree square light measured 3.2x
                    # brighter than the Lambertian model under its centre (CYCLES_NOTES.md).
                    raise InputError(f"area light spread {np.degrees(light.spread):.1f} degrees "
                                     "is not supported (only 180)", subject=f'light "{light.name}"',
                                     fix="set the light's Spread to 180 degrees",
                                     code="E-AREA-SPREAD")
                s_x = float(light.size)
                s_y = float(light.size if light.shape in ("SQUARE", "DISK") else light.size_y)
                dsk = light.shape in ("DISK", "ELLIPSE")
                a = s_x * s_y * (np.pi / 4 if dsk else 1.0)
                L = col / (np.pi * a) if a > 0 else col * 0
                p_est = float(col @ LUMA)
            kind.append(k)
            lum.append(max(float(col @ LUMA), 0.0))
            power.append(max(p_est, 0.0))
            rad.append(L)
            pos.append(m[:3, 3])
            axis.append(d)
            ex.append(x_axis)
            ey.append(y_axis)
            radius.append(r)
            cos_half.append(ch)
            smooth_inv.append(smi)
            sx.append(s_x)
            sy.append(s_y)
            disk.append(dsk)
            soft.append(bool(light.soft_falloff))
            area.append(a)
            self.names.append(light.name)
        # emissive triangles
        emission = scene.triangle_emission().astype(np.float64)
        tri_ids = np.flatnonzero(emission.max(axis=1) > 0)
        tp = scene.triangle_positions()[tri_ids].astype(np.float64)
        e1, e2 = tp[:, 1] - tp[:, 0], tp[:, 2] - tp[:, 0]
        cr = np.cross(e1, e2)
        tri_area = 0.5 * np.linalg.norm(cr, axis=1)
        keep = tri_area > 0
        tri_ids, tp, e1, e2, cr, tri_area = tri_ids[keep], tp[keep], e1[keep], e2[keep], cr[keep], tri_area[keep]
        n_an = len(kind)
        self.num_analytic = n_an
        self.emissive_triangles = tri_ids
        nt = len(tri_ids)

        def stack(xs, shape):
            return np.array(xs, np.float64).reshape(shape)

        tri_n = cr / np.maximum(np.linalg.norm(cr, axis=1, keepdims=True), 1e-30)
        self.kind = np.concatenate([np.array(kind, np.int64), np.full(nt, TRIANGLE, np.int64)])
        self.radiance = np.concatenate([stack(rad, (-1, 3)), emission[tri_ids]])
        self.pos = np.concatenate([stack(pos, (-1, 3)), tp[:, 0]])
        self.axis = np.concatenate([stack(axis, (-1, 3)), tri_n])
        self.ex = np.concatenate([stack(ex, (-1, 3)), e1])
        self.ey = np.concatenate([stack(ey, (-1, 3)), e2])
        pad = np.zeros(nt)
        self.radius = np.concatenate([stack(radius, (-1,)), pad])
        self.cos_half = np.concatenate([stack(cos_half, (-1,)), pad])
        self.smooth_inv = np.concatenate([stack(smooth_inv, (-1,)), pad])
        self.size_x = np.concatenate([stack(sx, (-1,)), pad])
        self.size_y = np.concatenate([stack(sy, (-1,)), pad])
        self.disk = np.concatenate([np.array(disk, bool), np.zeros(nt, bool)])
        self.soft = np.concatenate([np.array(soft, bool), np.zeros(nt, bool)])
        self.area = np.concatenate([stack(area, (-1,)), tri_area])
        power_all = np.concatenate([stack(power, (-1,)),
                                    2 * np.pi * tri_area * (emission[tri_ids] @ LUMA)])
        self.count = len(self.kind)
        self.strategy = strategy
        # local selection: each analytic light's luminous power (strength for suns), and the
        # emissive triangles' bounding sphere and power (a group)
        self.lum = np.array(lum, np.float64)
        if nt:
            c = 0.5 * (tp.reshape(-1, 3).min(axis=0) + tp.reshape(-1, 3).max(axis=0))
            rr = float(np.linalg.norm(tp.reshape(-1, 3) - c, axis=1).max())
            self.tri_group = np.array([*c, max(rr, 1e-6), float(power_all[n_an:].sum())])
        else:
            self.tri_group = np.zeros(5)
        self.entry_of_triangle = np.full(scene.num_triangles, -1, np.int64)
        self.entry_of_triangle[tri_ids] = n_an + np.arange(nt)
        if self.count and strategy != "uniform" and power_all.sum() > 0:
            pmf = power_all / power_all.sum()
        elif self.count:
            pmf = np.full(self.count, 1.0 / self.count)
        else:
            pmf = np.zeros(0)
        self.set_pmf(pmf)

    def set_pmf(self, pmf: np.ndarray) -> None:
        """Use this (K,) selection distribution (radiosity restricts it to one emitter); the
        group tables of local selection follow it."""
        a = self.num_analytic
        self.pmf = pmf
        self.cdf = np.cumsum(pmf)
        if self.count:
            self.cdf[self.cdf >= self.cdf[-1]] = 1.0
        g = np.zeros(a + 1)
        g[:a] = pmf[:a]
        g[a] = pmf[a:].sum()
        self.group_pmf = g
        t = pmf[a:]
        self.tri_pmf = t / t.sum() if t.sum() > 0 else np.zeros_like(t)
        self.tri_cdf = np.cumsum(self.tri_pmf)
        if t.sum() > 0:
            self.tri_cdf[self.tri_cdf >= self.tri_cdf[-1]] = 1.0
        self.local = bool(self.strategy == "local" and 1 <= a <= LOCAL_MAX
                          and (g > 0).sum() >= 2)

    @property
    def empty(self) -> bool:
        return self.count == 0

    def group_probs(self, p: np.ndarray, n: np.ndarray | None = None) -> np.ndarray:
        """(N, A+1) local selection probabilities of the A analytic lights and of the emissive
        triangles' group at points p (N,3) with normals n (N,3; None: any orientation)."""
        a = self.num_analytic
        p = np.asarray(p, np.float64)
        imp = np.zeros((len(p), a + 1))
        for j in range(a):
            k = self.kind[j]
            if k == SUN:
                w = np.broadcast_to(-self.axis[j], p.shape)
                margin = np.sqrt(max(0.0, 1.0 - self.cos_half[j] ** 2))
                e = np.full(len(p), self.lum[j])
            else:
                v = self.pos[j] - p
                d2 = np.einsum("ij,ij->i", v, v)
                d = np.sqrt(np.maximum(d2, 1e-24))
                w = v / d[:, None]
                if k == AREA:
                    s = 0.5 * np.hypot(self.size_x[j], self.size_y[j])
                    cl = np.clip(-(w @ self.axis[j]) + s / d, 0.0, 1.0)
                    e = self.lum[j] * cl / (np.pi * np.maximum(d2, self.area[j] / np.pi))
                else:
                    s = self.radius[j]
                    e = self.lum[j] / (4 * np.pi * np.maximum(d2 + s * s, 1e-24))
                    if k == SPOT:
                        x = -(w @ self.axis[j]) + s / d
                        si = self.smooth_inv[j]
                        e = e * ((x > self.cos_half[j]).astype(float) if np.isinf(si)
                                 else smoothstep((x - self.cos_half[j]) * si))
                margin = s / d
            if n is not None:
                e = e * np.clip(np.einsum("ij,ij->i", n, w) + margin, 0.0, 1.0)
            imp[:, j] = e
        if self.group_pmf[a] > 0:
            c, r, pw = self.tri_group[:3], self.tri_group[3], self.tri_group[4]
            d2 = np.einsum("ij,ij->i", c - p, c - p)
            imp[:, a] = pw / (2 * np.pi * np.maximum(d2, r * r))
        imp *= self.group_pmf > 0
        tot = imp.sum(axis=1, keepdims=True)
        ok = np.isfinite(tot) & (tot > 0)
        with np.errstate(invalid="ignore", divide="ignore"):
            mixed = (1 - DEFENSIVE) * imp / tot + DEFENSIVE * self.group_pmf
        return np.where(ok, mixed, self.group_pmf)

    def select(self, p: np.ndarray, n: np.ndarray | None, u_select: np.ndarray):
        """The emitter entry (N,) int64 chosen by ``u_select`` (N,) at points p (N,3), normals
        n, and its selection probability (N,)."""
        if not self.local:
            idx = sample_discrete(self.cdf, u_select)
            return idx, self.pmf[idx]
        a = self.num_analytic
        g = self.group_probs(p, n)
        cg = np.cumsum(g, axis=1)
        last = np.flatnonzero(self.group_pmf > 0)[-1]
        grp = np.minimum((cg <= u_select[:, None]).sum(axis=1), last)
        prob = g[np.arange(len(g)), grp]
        idx = grp.astype(np.int64)
        tri = grp == a
        if tri.any():
            below = cg[tri, a] - g[tri, a]
            ut = np.clip((u_select[tri] - below) / g[tri, a], 0.0, 1.0 - 1e-16)
            t = sample_discrete(self.tri_cdf, ut)
            idx[tri] = a + t
            prob[tri] *= self.tri_pmf[t]
        return idx, prob

    def selection_pdf(self, entry: np.ndarray, p: np.ndarray, n: np.ndarray | None) -> np.ndarray:
        """(N,) probability that `select` picks emissive-triangle entries ``entry`` at p, n."""
        if not self.local:
            return self.pmf[entry]
        a = self.num_analytic
        return self.group_probs(p, n)[:, a] * self.tri_pmf[entry - a]

    def sample(self, p: np.ndarray, u_select: np.ndarray, u: np.ndarray,
               normal: np.ndarray | None = None) -> LightSample:
        """Sample one emitter point per shading point.

        p: (N,3) shading points; u_select: (N,) and u: (N,2) uniforms in [0,1); normal: (N,3) their
        normals (local selection weighs lights by the receiver's cosine; None: ignored).
        """
        n = len(p)
        if self.empty or n == 0:
            wi = np.zeros((n, 3))
            wi[:, 2] = 1.0
            return LightSample(wi, np.zeros(n), np.zeros((n, 3)), np.zeros(n), np.zeros(n, bool))
        p = np.asarray(p, np.float64)
        idx, pmf = self.select(p, normal, u_select)
        return self.sample_entries(idx, pmf, p, u, normal)

    def sample_entries(self, idx: np.ndarray, pmf: np.ndarray, p: np.ndarray, u: np.ndarray,
                       normal: np.ndarray | None = None) -> LightSample:
        """A point on emitter entry idx (N,) int64, chosen with probability pmf (N,), per
        shading point p (N,3), placed by u (N,2). `sample` = `select` + this; pmf = 1 samples
        an analytic light for sure (every one at a path's first vertex; an emissive
        triangle's pdf is always the selection's)."""
        n = len(p)
        p = np.asarray(p, np.float64)
        wi = np.zeros((n, 3))
        wi[:, 2] = 1.0
        dist = np.zeros(n)
        weight = np.zeros((n, 3))
        pdf = np.zeros(n)
        kind = self.kind[idx]
        for k, fn in ((POINT, self._point), (SPOT, self._point), (SUN, self._sun),
                      (AREA, self._area), (TRIANGLE, self._triangle)):
            m = np.flatnonzero(kind == k)
            if m.size:
                w, d, wt = fn(idx[m], p[m], u[m])
                wi[m], dist[m] = w, d
                weight[m] = wt / pmf[m, None]
        weight = np.where(np.isfinite(weight), weight, 0.0)
        hittable = kind == TRIANGLE
        if hittable.any():
            h = np.flatnonzero(hittable)
            pdf[h] = self.triangle_pdf(self.emissive_triangles[idx[h] - self.num_analytic],
                                       p[h], wi[h], dist[h], None if normal is None else normal[h])
        return LightSample(wi, dist, weight, pdf, hittable, idx)

    def triangle_pdf(self, tri: np.ndarray, p: np.ndarray, wi: np.ndarray, dist: np.ndarray,
                     n: np.ndarray | None = None) -> np.ndarray:
        """Solid-angle pdf (selection included) that `sample` picks the point at distance
        ``dist`` along ``wi`` from ``p`` (normal ``n``) on scene triangle ``tri`` (0 for
        non-emissive ones)."""
        e = self.entry_of_triangle[tri]
        ok = e >= 0
        out = np.zeros(len(tri))
        if ok.any():
            ee = e[ok]
            sel = self.selection_pdf(ee, p[ok], None if n is None else n[ok])
            cos_l = np.abs(np.einsum("ij,ij->i", self.axis[ee], wi[ok]))
            area_pdf = sel / self.area[ee]
            with np.errstate(divide="ignore", invalid="ignore"):
                by_area = np.where(cos_l > 0, area_pdf * dist[ok] ** 2 / cos_l, np.inf)
            omega, _, _, _ = self._solid_angle(ee, p[ok])
            out[ok] = np.where(self._by_angle(ee, p[ok], omega), sel / np.maximum(omega, 1e-300), by_area)
        return out

    # --------------------------------------------------------------- per-kind samplers
    # each: (idx (M,), p (M,3), u (M,2)) -> (wi (M,3), dist (M,), L/pdf (M,3))

    def _point(self, idx, p, u):
        c = self.pos[idx]
        r = self.radius[idx]
        L = self.radiance[idx]
        to_p = p - c
        d = np.linalg.norm(to_p, axis=1)
        d_safe = np.maximum(d, 1e-12)
        axis = to_p / d_safe[:, None]  # from the light to the shading point
        wi = -axis.copy()
        dist = d.copy()
        value = L / d_safe[:, None] ** 2  # r = 0: intensity / d^2
        disk = (r > 0) & self.soft[idx]
        if disk.any():  # Lambertian disk of radius r facing p
            t, b = orthonormal_basis(axis[disk])
            q2 = sample_concentric_disk(u[disk]) * r[disk, None]
            q = c[disk] + q2[:, :1] * t + q2[:, 1:] * b
            v = q - p[disk]
            dd = np.linalg.norm(v, axis=1)
            w = v / np.maximum(dd, 1e-12)[:, None]
            cos_l = np.maximum(np.einsum("ij,ij->i", axis[disk], -w), 0.0)
            wi[disk], dist[disk] = w, dd
            value[disk] = L[disk] * (cos_l * np.pi * r[disk] ** 2 / np.maximum(dd, 1e-12) ** 2)[:, None]
        sphere = (r > 0) & ~self.soft[idx]
        if sphere.any():
            rs, ds = r[sphere], d_safe[sphere]
            outside = ds > rs
            cos_max = np.where(outside, np.sqrt(np.maximum(0.0, 1 - (rs / ds) ** 2)), -1.0)
            loc = sample_uniform_cone(u[sphere], cos_max)
            w = to_world(loc, -axis[sphere])
            cos_t = loc[:, 2]
            t_hit = ds * cos_t - np.sqrt(np.maximum(0.0, rs ** 2 - ds ** 2 * (1 - cos_t ** 2)))
            t_hit = np.where(outside, t_hit,
                             ds * cos_t + np.sqrt(np.maximum(0.0, rs ** 2 - ds ** 2 * (1 - cos_t ** 2))))
            wi[sphere], dist[sphere] = w, t_hit
            value[sphere] = L[sphere] * (2 * np.pi * (1 - cos_max))[:, None]
        spot = self.kind[idx] == SPOT
        if spot.any():
            # Cycles evaluates the cone on each sampled ray (light point -> p), so a spot of
            # radius r has a penumbra about asin(r/d) wide; inside a sphere light, no cone.
            cos_a = np.einsum("ij,ij->i", self.axis[idx[spot]], -wi[spot])
            ch = self.cos_half[idx[spot]]
            si = self.smooth_inv[idx[spot]]
            hard = np.isinf(si)
            att = np.where(hard, (cos_a > ch).astype(float), smoothstep((cos_a - ch) * np.where(hard, 0, si)))
            inside = sphere[spot] & (d[spot] <= r[spot])
            value[spot] *= np.where(inside, 1.0, att)[:, None]
        return wi, dist, value

    def _sun(self, idx, p, u):
        to_sun = -self.axis[idx]
        ch = self.cos_half[idx]
        L = self.radiance[idx]
        delta = ch >= 1.0
        loc = sample_uniform_cone(u, ch)
        wi = np.where(delta[:, None], to_sun, to_world(loc, to_sun))
        value = np.where(delta[:, None], L, L * (2 * np.pi * (1 - ch))[:, None])
        return wi, np.full(len(idx), np.inf), value

    def _area(self, idx, p, u):
        sx, sy = self.size_x[idx], self.size_y[idx]
        disk = self.disk[idx]
        local = np.where(disk[:, None], 0.5 * sample_concentric_disk(u), u - 0.5)
        q = (self.pos[idx] + (local[:, :1] * sx[:, None]) * self.ex[idx]
             + (local[:, 1:] * sy[:, None]) * self.ey[idx])
        v = q - p
        dd = np.maximum(np.linalg.norm(v, axis=1), 1e-12)
        w = v / dd[:, None]
        cos_l = np.einsum("ij,ij->i", self.axis[idx], -w)  # light emits along axis (-Z)
        value = self.radiance[idx] * (np.maximum(cos_l, 0.0) * self.area[idx] / dd ** 2)[:, None]
        return w, dd, value

    def _solid_angle(self, idx, p):
        """Solid angle (M,) of emissive-triangle entries ``idx`` seen from p, and the unit
        corner directions."""
        a = self.pos[idx] - p
        b = a + self.ex[idx]
        c = a + self.ey[idx]
        a, b, c = (v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-30) for v in (a, b, c))
        return spherical_triangle_area(a, b, c), a, b, c

    def _by_angle(self, idx, p, omega):
        """(M,) bool: emissive-triangle entries ``idx`` sampled by solid angle from p (near, and
        not too small to map accurately), the rest by area."""
        c = self.pos[idx] + (self.ex[idx] + self.ey[idx]) / 3.0
        d2 = np.einsum("ij,ij->i", c - p, c - p)
        return (d2 < SOLID_ANGLE_NEAR * self.area[idx]) & (omega > SOLID_ANGLE_MIN)

    def _triangle(self, idx, p, u):
        """Uniform in solid angle (Arvo) where the triangle is near (closer than 4 x the square
        root of its area) and looks big enough for that map to be accurate, so nearby emitters
        are sampled without the 1/d^2 spike of area sampling; uniform in area otherwise."""
        omega, a, b_, c = self._solid_angle(idx, p)
        by_angle = self._by_angle(idx, p, omega)
        b = sample_triangle(u)
        q = self.pos[idx] + b[:, :1] * self.ex[idx] + b[:, 1:] * self.ey[idx]
        v = q - p
        dd = np.maximum(np.linalg.norm(v, axis=1), 1e-12)
        w = v / dd[:, None]
        cos_l = np.abs(np.einsum("ij,ij->i", self.axis[idx], w))
        value = self.radiance[idx] * (cos_l * self.area[idx] / dd ** 2)[:, None]
        if by_angle.any():
            k = np.flatnonzero(by_angle)
            ws, _ = sample_spherical_triangle(a[k], b_[k], c[k], u[k])
            n = self.axis[idx[k]]
            denom = np.einsum("ij,ij->i", n, ws)
            t = np.einsum("ij,ij->i", n, self.pos[idx[k]] - p[k]) / np.where(denom != 0, denom, 1e-30)
            w[k], dd[k] = ws, np.maximum(t, 0.0)
            value[k] = self.radiance[idx[k]] * np.where(t > 0, omega[k], 0.0)[:, None]
        return w, dd, value


"""A vectorised 2.5-D column ray caster: walls and parked cars by ray/segment intersection per
image column, the road by inverse perspective per pixel, trees and lamp posts as depth-tested
billboards, then light, fog, rain, exposure and noise.

The camera is a pinhole 1.65 m above the road, looking level along its heading; column ``x`` casts
the ray ``forward + xc * right`` whose parameter is the forward depth, so a wall hit at parameter
``t`` spans the image rows where ``1.65 - (y - cy) / f * t`` lies within the wall's height.
"""

from __future__ import annotations

import cv2
import numpy as np

from lcdzoo_world.appearance import Schedule
from lcdzoo_world.textures import TPM
from lcdzoo_world.town import GROUND_RES, Town

CAMERA_HEIGHT = 1.65
FAR = 220.0  # metres: nothing is drawn beyond
NEAR = 0.3
SKY_DEPTH = 2 * FAR  # metres of air that fog has in front of the sky


def _cross(ax, az, bx, bz):
    return ax * bz - az * bx


class Renderer:
    """Renders frames of one town at one resolution; holds precomputed per-resolution tables."""

    def __init__(self, town: Town, width: int, height: int, hfov_deg: float, schedule: Schedule, seed: int):
        self.town, self.w, self.h, self.sched = town, width, height, schedule
        self.f = (width / 2) / np.tan(np.radians(hfov_deg) / 2)
        self.cx, self.cy = width / 2, height / 2
        self.xc = ((np.arange(width) + 0.5 - self.cx) / self.f).astype(np.float64)
        self.vy = ((np.arange(height) + 0.5 - self.cy) / self.f).astype(np.float64)
        self.tan_half = float(self.xc[-1]) + 0.05
        self.atlas = town.atlas.reshape(-1, 3)
        self.alpha = town.alpha.reshape(-1)
        self.aw = town.atlas.shape[1]
        t = town
        self.seg_len = np.linalg.norm(t.p1 - t.p0, axis=1)
        rows_below = self.vy > 0
        self.ground_rows = np.flatnonzero(rows_below)
        self.ground_z = CAMERA_HEIGHT / self.vy[rows_below]  # forward depth of each road row
        rng = np.random.default_rng(np.random.SeedSequence([seed, 30]))
        self.noise_bank = rng.standard_normal((6, height, width, 3)).astype(np.float32)
        self.rain_bank = np.zeros((4, height, width), np.float32)
        for k in range(4):
            for _ in range(width * height // 300 + 5):
                x, y = int(rng.integers(0, width)), int(rng.integers(0, height))
                ln = int(rng.integers(max(2, height // 20), max(3, height // 6)))
                cv2.line(self.rain_bank[k], (x, y), (x + ln // 4, y + ln), 1.0, 1)
        # cloud panorama: azimuth x elevation, blurred noise
        pano = rng.random((64, 512)).astype(np.float32)
        pano = cv2.GaussianBlur(cv2.resize(pano, (2048, 128)), (0, 0), 6)
        self.pano = (pano - pano.min()) / (np.ptp(pano) + 1e-6)
        self._cars: dict[int, tuple] = {}
        self.vy32 = self.vy.astype(np.float32)
        self.ground_z32 = self.ground_z.astype(np.float32)
        self.ground_flat = town.ground.reshape(-1)
        self.ground_tint = np.array([1.0, 0.99, 0.96], np.float32)
        self.r0 = int(self.ground_rows[0])
        self.style_floor32 = town.style_floor.astype(np.float32)
        sky_rows = np.flatnonzero(self.vy <= 0)
        self.az_cols = np.arctan(self.xc)
        self.sky_elev = np.clip((-self.vy[sky_rows] * 2.2 * self.pano.shape[0]).astype(np.int32), 0, self.pano.shape[0] - 1)
        grad = np.clip(-self.vy[sky_rows] * 2.5, 0, 1)[:, None, None]
        self.sky_base = (np.array([200, 215, 235], np.float32) * (1 - grad)
                         + np.array([110, 150, 215], np.float32) * grad - 35.0).astype(np.float32)
        self.sky_base = np.broadcast_to(self.sky_base, (len(sky_rows), width, 3))

    def dxg(self, f: float, r: float) -> np.ndarray:
        """Per-column ray direction component, in ground-map pixels per metre of depth."""
        return (f + self.xc * r) / GROUND_RES

    # -- parked cars of an epoch, as wall-like segments ------------------------------------------
    def _car_segments(self, epoch: int) -> tuple:
        if epoch in self._cars:
            return self._cars[epoch]
        t = self.town
        eff = np.where(t.car_volatile < self.sched.car_change, epoch, 0)
        h = (t.car_seed * 2654435761 + eff * 40503 + 12345) % (1 << 31)
        present = (h % 1000) < 600
        model = (h // 1000) % len(t.car_size)
        p0, p1, rect, normal = [], [], [], []
        for c, d, m in zip(t.car_pos[present], t.car_dir[present], model[present]):
            length, width, _ = t.car_size[m]
            n = np.array([d[1], -d[0]])
            a, b = d * length / 2, n * width / 2
            corners = [c - a - b, c + a - b, c + a + b, c - a + b]
            for k in range(4):
                q0, q1 = corners[k], corners[(k + 1) % 4]
                e = (q1 - q0) / np.linalg.norm(q1 - q0)
                p0.append(q0)
                p1.append(q1)
                rect.append(t.car_side[m] if k % 2 == 0 else t.car_rear[m])
                normal.append((e[1], -e[0]))
        out = (np.asarray(p0).reshape(-1, 2), np.asarray(p1).reshape(-1, 2),
               np.asarray(rect).reshape(-1, 4), np.asarray(normal).reshape(-1, 2),
               np.array([t.car_size[m][2] for m in model[present] for _ in range(4)]))
        self._cars[epoch] = out
        return out

    def _cast(self, c, fwd, right, p0, p1, normal):
        """Nearest hit per column among visible segments: (t, index, s) with t = inf for none."""
        w = self.w
        rel0, rel1 = p0 - c, p1 - c
        z0, z1 = rel0 @ fwd, rel1 @ fwd
        x0, x1 = rel0 @ right, rel1 @ right
        th = self.tan_half
        vis = (np.maximum(z0, z1) > NEAR) & (np.minimum(z0, z1) < FAR)
        vis &= ~((x0 > th * z0) & (x1 > th * z1)) & ~((x0 < -th * z0) & (x1 < -th * z1))
        vis &= np.einsum("ij,ij->i", normal, -rel0) > 0
        idx = np.flatnonzero(vis)
        best_t, best_j, best_s = np.full(w, np.inf), np.zeros(w, np.int64), np.zeros(w)
        if idx.size == 0:
            return best_t, best_j, best_s
        # nearest segments first: a column whose hit is nearer than every remaining segment is done
        zmin = np.maximum(np.minimum(z0, z1), NEAR)[idx]
        order = np.argsort(zmin, kind="stable")
        idx, zmin = idx[order], zmin[order]
        e_all = (p1 - p0)[idx]
        q_all = rel0[idx]
        dx_all = fwd[0] + self.xc * right[0]
        dz_all = fwd[1] + self.xc * right[1]
        cols = np.arange(w)
        start, chunk = 0, 48
        while start < idx.size and cols.size:
            q, e = q_all[start : start + chunk], e_all[start : start + chunk]
            dx, dz = dx_all[cols], dz_all[cols]
            denom = _cross(dx[:, None], dz[:, None], e[None, :, 0], e[None, :, 1])
            with np.errstate(divide="ignore", invalid="ignore"):
                inv = 1.0 / denom
                tt = _cross(q[None, :, 0], q[None, :, 1], e[None, :, 0], e[None, :, 1]) * inv
                ss = _cross(q[None, :, 0], q[None, :, 1], dx[:, None], dz[:, None]) * inv
            ok = (tt > NEAR) & (ss >= 0) & (ss <= 1) & (tt < FAR)
            tt = np.where(ok, tt, np.inf)
            j = np.argmin(tt, axis=1)
            rows = np.arange(cols.size)
            tj = tt[rows, j]
            better = tj < best_t[cols]
            cb = cols[better]
            best_t[cb], best_j[cb], best_s[cb] = tj[better], idx[start + j[better]], ss[rows, j][better]
            start += chunk
            chunk *= 2
            if start < idx.size:
                cols = cols[best_t[cols] > zmin[start]]
        return best_t, best_j, best_s

    def render(self, k: int, xz: np.ndarray, psi: float) -> np.ndarray:
        """Frame ``k`` at position ``xz`` and heading ``psi``: float32 RGB in 0..255."""
        t, sch = self.town, self.sched
        c = np.asarray(xz, np.float64)
        fwd = np.array([np.sin(psi), np.cos(psi)])
        right = np.array([np.cos(psi), -np.sin(psi)])
        # ---- walls
        tw, seg, s = self._cast(c, fwd, right, t.p0, t.p1, t.normal)
        hit = np.isfinite(tw)
        self.last_columns = (t.style[seg], t.street[seg], hit)  # what each column sees (figures, benchmarks)
        tw_f = np.where(hit, tw, FAR)
        u = t.u0[seg] + s * self.seg_len[seg]
        st = t.style[seg]
        bh = np.where(hit, t.height[seg], -1.0).astype(np.float32)
        fh, gh = self.style_floor32[st, 0], self.style_floor32[st, 1]
        hh = CAMERA_HEIGHT - self.vy32[:, None] * tw_f.astype(np.float32)[None, :]  # (h, w) wall height
        wall = (hh >= 0) & (hh < bh[None, :])
        up, gr = t.style_upper[st], t.style_ground[st]
        ut = np.floor(u * TPM).astype(np.int32)
        txg = gr[:, 1] + ut % gr[:, 3]
        txu = up[:, 1] + ut % up[:, 3]
        hpx = (hh * TPM).astype(np.int32)
        tyg = gr[:, 0] + np.clip(gr[:, 2] - 1 - hpx, 0, gr[:, 2] - 1)
        hu = hh - gh[None, :]
        upx = ((hu - fh[None, :] * np.floor(hu / fh[None, :])) * TPM).astype(np.int32)
        tyu = up[:, 0] + np.clip(up[:, 2] - 1 - upx, 0, up[:, 2] - 1)
        ground_floor = hh < gh[None, :]
        flat = np.where(ground_floor, tyg * self.aw + txg, tyu * self.aw + txu)
        sg = t.sign[seg]
        has_sign = (sg >= 0) & hit
        if has_sign.any():
            sr = t.sign_rect[np.maximum(sg, 0)]
            spx = ((gh[None, :] - 0.1 - hh) * TPM).astype(np.int32)
            tys = sr[:, 0] + np.clip(spx, 0, sr[:, 2] - 1)
            txs = sr[:, 1] + np.clip(ut, 0, sr[:, 3] - 1)
            in_sign = has_sign[None, :] & (spx >= 0) & (spx < sr[:, 2]) & (hh < gh[None, :] - 0.1)
            flat = np.where(in_sign, tys * self.aw + txs, flat)
        img = self.atlas[flat].astype(np.float32)  # (h, w, 3)
        cornice = wall & (hh > bh[None, :] - 0.4)
        if cornice.any():
            np.copyto(img, t.style_cornice[st][None].astype(np.float32), where=cornice[..., None])
        sun = sch.sun[k]
        shade = (1 - sch.sun_strength[k]) * 0.75 + sch.sun_strength[k] * (
            0.45 + 0.9 * np.maximum(0.0, t.normal[seg] @ sun))
        light = np.where(wall, shade.astype(np.float32)[None, :], np.float32(1.0))
        depth = np.where(wall, tw_f.astype(np.float32)[None, :], np.float32(np.inf))
        # ---- parked cars (lower than the camera: only rows below the horizon, only columns they hit)
        r0 = self.r0
        cp0, cp1, crect, cnorm, cheight = self._car_segments(int(sch.epoch[k]))
        if len(cp0):
            tc, cseg, cs = self._cast(c, fwd, right, cp0, cp1, cnorm)
            ccols = np.flatnonzero(np.isfinite(tc) & (tc < tw_f))
            if ccols.size:
                tc_c, seg_c = tc[ccols].astype(np.float32), cseg[ccols]
                rr = crect[seg_c]
                ch = CAMERA_HEIGHT - self.vy32[r0:, None] * tc_c[None, :]
                cpx = (ch * TPM).astype(np.int32)
                ty = rr[:, 0] + np.clip(rr[:, 2] - 1 - cpx, 0, rr[:, 2] - 1)
                clen = np.linalg.norm(cp1[seg_c] - cp0[seg_c], axis=1)
                tx = rr[:, 1] + np.clip((cs[ccols] * clen * TPM).astype(np.int32), 0, rr[:, 3] - 1)
                cf = ty * self.aw + tx
                car = (ch >= 0) & (ch < cheight[seg_c][None, :]) & self.alpha[cf]
                sub_img = img[r0:, ccols]
                np.copyto(sub_img, self.atlas[cf], where=car[..., None])
                img[r0:, ccols] = sub_img
                light[r0:, ccols] = np.where(car, np.float32(0.85), light[r0:, ccols])
                depth[r0:, ccols] = np.where(car, tc_c[None, :], depth[r0:, ccols])
                wall[r0:, ccols] |= car
        # ---- road and sky (rows below the horizon are contiguous: a slice)
        gz = self.ground_z
        gx = (c[0] - t.ground_origin[0]) / GROUND_RES + gz[:, None] * self.dxg(fwd[0], right[0])[None, :]
        gy = (c[1] - t.ground_origin[1]) / GROUND_RES + gz[:, None] * self.dxg(fwd[1], right[1])[None, :]
        gi, gj = gy.astype(np.int32), gx.astype(np.int32)
        gmh, gmw = t.ground.shape[:2]
        inside = (gi >= 0) & (gi < gmh) & (gj >= 0) & (gj < gmw)
        grey = np.where(inside, self.ground_flat[np.where(inside, gi * gmw + gj, 0)], np.uint8(120))
        sub = ~wall[r0:]
        np.copyto(img[r0:], grey[..., None] * self.ground_tint, where=sub[..., None])
        depth[r0:] = np.where(sub, self.ground_z32[:, None], depth[r0:])
        sky = ~wall[:r0]
        pj = ((psi + self.az_cols + sch.clouds[k]) / (2 * np.pi) % 1.0 * self.pano.shape[1]).astype(np.int32)
        sky_col = self.sky_base + self.pano[self.sky_elev[:, None], pj[None, :]][..., None] * 70.0
        np.copyto(img[:r0], sky_col, where=sky[..., None])
        # ---- trees and lamp posts
        self._billboards(img, depth, c, fwd, right, tw_f)
        # ---- light, fog, rain, exposure, noise
        out = img * (light[..., None] * (sch.gain[k] * sch.exposure[k]).astype(np.float32))
        if sch.rain[k] > 0:
            r = float(sch.rain[k])
            out = out * (1 - 0.3 * r) + 0.3 * r * out.mean()
            out += (r * 60.0) * self.rain_bank[k % 4][..., None]
        fog_m = float(sch.fog[k])
        if np.isfinite(fog_m):
            a = 1.0 - np.exp(-np.minimum(depth, SKY_DEPTH) / fog_m)  # the sky fades only in thick fog
            fog_col = np.float32(0.8 * 255) * (sch.gain[k].astype(np.float32) * 0.5 + 0.5)
            out = out * (1 - a[..., None]).astype(np.float32) + a[..., None].astype(np.float32) * fog_col
        if sch.noise[k] > 0:
            out += np.float32(sch.noise[k]) * self.noise_bank[(k * 5 + 1) % len(self.noise_bank)]
        return out

    def _billboards(self, img, depth, c, fwd, right, wall_t):
        t = self.town
        if not len(t.bb_pos):
            return
        rel = t.bb_pos - c
        z = rel @ fwd
        x = rel @ right
        halfw = t.bb_size[:, 0] / 2
        vis = (z > 1.0) & (z < 120.0) & (np.abs(x) - halfw < self.tan_half * z)
        for i in np.flatnonzero(vis)[np.argsort(-z[vis])]:
            zi = z[i]
            wpx = t.bb_size[i, 0] * self.f / zi
            hpx = t.bb_size[i, 1] * self.f / zi
            if wpx < 0.7 or hpx < 1.5:
                continue
            x0 = self.cx + self.f * x[i] / zi - wpx / 2
            y1 = self.cy + self.f * CAMERA_HEIGHT / zi
            y0 = y1 - hpx
            c0, c1 = int(np.floor(x0)), int(np.ceil(x0 + wpx))
            r0, r1 = int(np.floor(y0)), int(np.ceil(y1))
            if c1 <= 0 or c0 >= self.w or r1 <= 0 or r0 >= self.h:
                continue
            if np.all(wall_t[max(c0, 0) : min(c1, self.w)] < zi):
                continue  # behind the buildings in every column it spans
            spr = cv2.resize(t.sprites[t.bb_kind[i]], (max(1, c1 - c0), max(1, r1 - r0)), interpolation=cv2.INTER_NEAREST)
            a0, a1 = max(0, -c0), (c1 - c0) - max(0, c1 - self.w)
            b0, b1 = max(0, -r0), (r1 - r0) - max(0, r1 - self.h)
            spr = spr[b0:b1, a0:a1]
            ys, xs = slice(max(r0, 0), min(r1, self.h)), slice(max(c0, 0), min(c1, self.w))
            m = (spr[..., 3] > 0.5) & (depth[ys, xs] > zi)
            if m.any():
                img[ys, xs][m] = spr[..., :3][m] * 255.0
                depth[ys, xs][m] = zi

"""The shape of the guaranteed envelope: the widest *pointwise* envelope at the threshold W.

A linear programme in the envelope coefficients of every analysed surface (``u_s``, ``l_s`` on
its uniform basis, µm) and one window position ``b_f`` per check field (waves): every check ray's
OPL, over *any* errors between the maps at its hits and including its margins, stays in its
field's window ``[b_f − W, b_f]``:

    T0_r + up_r   + Σ_s max(g u_s, g l_s)(x_{s,r}) ≤ b_f,
    T0_r − down_r + Σ_s min(g u_s, g l_s)(x_{s,r}) ≥ b_f − W,

and ``u_s ≥ t0_s``, ``l_s ≤ −t0_s`` at every grid point (no point tighter than the zero-centred
constant tolerance). The objective is the smallest mean width relative to each surface's weight
(for one surface: the mean width over its footprint, ``u_0 − l_0`` on the uniform basis), plus a
fixed perturbation of relative size 1e-7 that makes the optimum unique (so the same inputs give the
same maps, whatever path the simplex takes).

Solved by HiGHS (highspy) with constraint generation: a working set of rows (the extreme rays of
each field to start, then the most violated rays of every field and the most violated grid
points), a trust-region box on the coefficients that keeps the first programmes bounded, and rows
slack for a few rounds deleted with the basis carried over (``setBasis``), so every re-solve is a
warm dual simplex on a few hundred rows. The programme object is kept between bands of a run: a
band with other margins changes only row bounds.
"""
from __future__ import annotations

import math

import numpy as np

from ...errors import AnalysisError

__all__ = ["PointwiseLP", "TIE_BREAK"]

TIE_BREAK = 1e-7           # relative size of the objective's fixed perturbation
ADD_PER_FIELD = 8          # violated rays added per field and round (each side)
ADD_GRID = 40              # violated grid points added per surface and round (each side)
KEEP_ROUNDS = 3            # rounds a row may stay slack before it leaves the working set
VIOLATION_TOL = 1e-7       # waves (rays) / µm (grid): what counts as violated
MAX_ROUNDS = 400


class PointwiseLP:
    """The pointwise envelope programme of a run's check rays and analysed surfaces (see the
    module docstring). ``solve(model, threshold, floors)`` → ``(au, al, b)``: per surface the
    coefficient vectors (mm) and the window positions (waves)."""

    def __init__(self, model):
        import highspy

        self.highspy = highspy
        cr = model.cr
        self.F = cr.F
        self.field = cr.field
        self.surfs = model.surfaces
        self.ns = [s.m for s in self.surfs]
        self.Benv = [np.ascontiguousarray(s.B[:, :s.m]) for s in self.surfs]
        self.Qenv = [np.ascontiguousarray(s.space.B[:, :s.m]) for s in self.surfs]
        off = np.concatenate([[0], np.cumsum([2 * n for n in self.ns])]).astype(int)
        self.off = off
        self.ib = int(off[-1])                    # first window variable
        self.itau = self.ib + self.F
        self.nv = self.itau + 1
        lam = model.lam
        self.lam = lam
        # per ray and surface: the row coefficients (waves per µm) and on which side they sit
        self.gw = [s.g * 1e-3 / lam for s in self.surfs]
        h = highspy.Highs()
        h.setOptionValue("output_flag", False)
        inf = highspy.kHighsInf
        self.inf = inf
        h.addVars(self.nv, np.full(self.nv, -inf), np.full(self.nv, inf))
        cost = np.zeros(self.nv)
        cost[self.itau] = -1.0
        rng = np.random.default_rng(20261225)       # a fixed perturbation: the same on every machine
        for si, s in enumerate(self.surfs):
            o, n = off[si], self.ns[si]
            cost[o] -= 1e-3 / s.weight                # a little of every surface's own width
            cost[o + n] += 1e-3 / s.weight
            cost[o:o + 2 * n] += TIE_BREAK * rng.uniform(-1.0, 1.0, 2 * n)
        h.changeColsCost(self.nv, np.arange(self.nv, dtype=np.int32), cost)
        # width rows: (u_0 − l_0)_s − τ w_s ≥ 0
        for si, s in enumerate(self.surfs):
            o, n = off[si], self.ns[si]
            idx = np.array([o, o + n, self.itau], dtype=np.int32)
            h.addRow(0.0, inf, 3, idx, np.array([1.0, -1.0, -s.weight]))
        self.n_fixed_rows = len(self.surfs)
        self.h = h
        self.keys: list = []            # working-set rows after the fixed ones: (kind, i[, s])
        self.key_set: set = set()
        self.age: dict = {}
        self.box = None
        self.T0w = self.upw = self.downw = None
        self.threshold = None
        self.floors = None

    # -- rows ------------------------------------------------------------------------------------
    def _ray_rows(self, kind: str, idx: np.ndarray):
        """Dense rows (len(idx), nv) and bounds of the hi/lo rows of rays ``idx``."""
        A = np.zeros((idx.size, self.nv))
        for si, s in enumerate(self.surfs):
            o, n = self.off[si], self.ns[si]
            gi = self.gw[si][idx]
            Bi = self.Benv[si][idx] * gi[:, None]
            neg = gi < 0
            # hi row: max(g u, g l) = g l where g < 0 ; lo row: min(g u, g l) = g u where g < 0
            use_l = neg if kind == "hi" else ~neg
            A[use_l, o + n:o + 2 * n] = Bi[use_l]
            A[~use_l, o:o + n] = Bi[~use_l]
        A[np.arange(idx.size), self.ib + self.field[idx]] = -1.0
        if kind == "hi":
            return A, np.full(idx.size, -self.inf), -(self.T0w[idx] + self.upw[idx])
        return A, -(self.T0w[idx] - self.downw[idx]) - self.threshold, np.full(idx.size, self.inf)

    def _grid_rows(self, kind: str, si: int, idx: np.ndarray):
        s = self.surfs[si]
        o, n = self.off[si], self.ns[si]
        A = np.zeros((idx.size, self.nv))
        Q = self.Qenv[si][idx]
        fl = self.floors[si]
        if kind == "fu":
            A[:, o:o + n] = Q
            return A, np.full(idx.size, fl), np.full(idx.size, self.inf)
        A[:, o + n:o + 2 * n] = Q
        return A, np.full(idx.size, -self.inf), np.full(idx.size, -fl)

    def _rows_of(self, keys):
        """Rows of a list of keys, grouped by kind (in the order given)."""
        out_A, out_l, out_u = [], [], []
        groups: dict = {}
        for pos, key in enumerate(keys):
            groups.setdefault((key[0], key[2] if len(key) > 2 else -1), []).append((pos, key[1]))
        order = []
        for (kind, si), items in groups.items():
            idx = np.array([i for _, i in items], np.intp)
            if kind in ("hi", "lo"):
                A, lo, up = self._ray_rows(kind, idx)
            else:
                A, lo, up = self._grid_rows(kind, si, idx)
            out_A.append(A)
            out_l.append(lo)
            out_u.append(up)
            order += [pos for pos, _ in items]
        A = np.vstack(out_A)
        lo, up = np.concatenate(out_l), np.concatenate(out_u)
        inv = np.empty(len(order), np.intp)
        inv[np.asarray(order)] = np.arange(len(order))
        return A[inv], lo[inv], up[inv]

    def _add(self, keys: list) -> int:
        keys = [k for k in keys if k not in self.key_set]
        if not keys:
            return 0
        A, lo, up = self._rows_of(keys)
        nz = A != 0
        starts = np.concatenate([[0], np.cumsum(nz.sum(axis=1))[:-1]]).astype(np.int32)
        self.h.addRows(A.shape[0], lo, up, int(nz.sum()), starts, np.nonzero(nz)[1].astype(np.int32), A[nz])
        self.keys += keys
        self.key_set |= set(keys)
        return len(keys)

    def _refresh_bounds(self) -> None:
        """New margins, threshold or floors: every working row's bounds again."""
        if not self.keys:
            return
        _, lo, up = self._rows_of(self.keys)
        idx = np.arange(self.n_fixed_rows, self.n_fixed_rows + len(self.keys), dtype=np.int32)
        self.h.changeRowsBounds(idx.size, idx, lo, up)

    def _set_box(self, box: float, wbox: float) -> None:
        self.box, self.wbox = box, wbox
        lo = np.full(self.nv, -box)
        up = np.full(self.nv, box)
        lo[self.ib:self.itau], up[self.ib:self.itau] = -wbox, wbox
        lo[self.itau], up[self.itau] = -self.inf, self.inf
        self.h.changeColsBounds(self.nv, np.arange(self.nv, dtype=np.int32), lo, up)

    # -- solve -----------------------------------------------------------------------------------
    def solve(self, model, threshold: float, floors):
        """The envelope of ``model`` (its margins) at ``threshold`` (waves) with floors (mm)."""
        lam = self.lam
        self.T0w, self.upw, self.downw = model.T0 / lam, model.up / lam, model.down / lam
        self.threshold = float(threshold)
        self.floors = [float(f) * 1e3 for f in floors]
        self._refresh_bounds()
        if self.box is None:
            gmin = min(float(np.min(np.abs(s.g))) for s in self.surfs)
            room = threshold * lam / max(gmin, 1e-12) * 1e3         # µm: the largest sag a window allows
            self._set_box(4.0 * room, 4.0 * (threshold + float(np.max(np.abs(self.T0w))) + 1.0))
        if not self.keys:
            self._seed()
        rounds = 0
        while True:
            rounds += 1
            if rounds > MAX_ROUNDS:
                raise AnalysisError("the pointwise envelope LP did not settle in its round limit")
            x = self._run()
            added = self._add(self._violations(x))
            if added == 0:
                at_box = np.abs(x[:self.ib]) >= self.box * (1 - 1e-9)
                if at_box.any():
                    self._set_box(self.box * 4.0, self.wbox)
                    continue
                break
            self._prune(added)
        self.rounds = rounds
        au, al = [], []
        for si, n in enumerate(self.ns):
            o = self.off[si]
            full = self.surfs[si].n
            au.append(np.concatenate([x[o:o + n], np.zeros(full - n)]) * 1e-3)
            al.append(np.concatenate([x[o + n:o + 2 * n], np.zeros(full - n)]) * 1e-3)
        return au, al, x[self.ib:self.itau].copy()

    def _run(self):
        h = self.h
        h.run()
        st = h.getModelStatus()
        name = str(st).split(".")[-1]
        if name != "kOptimal":
            h.clearSolver()
            h.run()
            st = h.getModelStatus()
            name = str(st).split(".")[-1]
        if name == "kInfeasible":
            raise AnalysisError("no pointwise envelope exists: the nominal system with its margins does not fit W "
                                "at some field")
        if name != "kOptimal":
            raise AnalysisError(f"the pointwise envelope LP failed ({h.modelStatusToString(st)})")
        return np.asarray(h.getSolution().col_value)

    def _seed(self) -> None:
        keys = []
        for f in range(self.F):
            sl = np.flatnonzero(self.field == f)
            o = sl[np.argsort(self.T0w[sl], kind="stable")]
            keys += [("hi", int(i)) for i in o[-4:]] + [("lo", int(i)) for i in o[:4]]
        for si, s in enumerate(self.surfs):
            M = self.Qenv[si].shape[0]
            keys += [("fu", int(i), si) for i in range(0, M, 97)] + [("fl", int(i), si) for i in range(0, M, 97)]
        self._add(keys)

    def _violations(self, x) -> list:
        hi = np.zeros(self.T0w.size)
        lo = np.zeros(self.T0w.size)
        for si, s in enumerate(self.surfs):
            o, n = self.off[si], self.ns[si]
            gu = self.gw[si] * (self.Benv[si] @ x[o:o + n])
            gl = self.gw[si] * (self.Benv[si] @ x[o + n:o + 2 * n])
            hi += np.maximum(gu, gl)
            lo += np.minimum(gu, gl)
        b = x[self.ib:self.itau][self.field]
        vhi = self.T0w + self.upw + hi - b
        vlo = (b - self.threshold) - (self.T0w - self.downw + lo)
        keys = []
        for kind, v in (("hi", vhi), ("lo", vlo)):
            bad = np.flatnonzero(v > VIOLATION_TOL)
            if not bad.size:
                continue
            fb = self.field[bad]
            order = np.lexsort((-v[bad], fb))
            b2, f2 = bad[order], fb[order]
            first = np.flatnonzero(np.r_[True, f2[1:] != f2[:-1]])
            last = np.r_[first[1:], b2.size]
            for s0, e0 in zip(first, last):
                keys += [(kind, int(i)) for i in b2[s0:min(e0, s0 + ADD_PER_FIELD)] if (kind, int(i)) not in self.key_set]
        for si, s in enumerate(self.surfs):
            o, n = self.off[si], self.ns[si]
            fl = self.floors[si]
            Q = self.Qenv[si]
            for kind, v in (("fu", fl - Q @ x[o:o + n]), ("fl", Q @ x[o + n:o + 2 * n] + fl)):
                bad = np.flatnonzero(v > VIOLATION_TOL)
                bad = bad[np.argsort(-v[bad], kind="stable")]
                keys += [(kind, int(i), si) for i in bad if (kind, int(i), si) not in self.key_set][:ADD_GRID]
        return keys

    def _prune(self, just_added: int) -> None:
        """Delete rows that have been slack (basic) for KEEP_ROUNDS rounds, keeping the basis."""
        hs = self.highspy
        bas = self.h.getBasis()
        rs = list(bas.row_status)
        n_old = len(self.keys) - just_added
        dele = []
        for r in range(n_old):
            key = self.keys[r]
            if rs[self.n_fixed_rows + r] == hs.HighsBasisStatus.kBasic:
                a = self.age.get(key, 0) + 1
                self.age[key] = a
                if a >= KEEP_ROUNDS:
                    dele.append(r)
            else:
                self.age.pop(key, None)
        if not dele:
            return
        ds = set(dele)
        rows = np.array([self.n_fixed_rows + r for r in dele], dtype=np.int32)
        self.h.deleteRows(rows.size, rows)
        nb = hs.HighsBasis()
        nb.col_status = list(bas.col_status)
        nb.row_status = rs[:self.n_fixed_rows] + [s for r, s in enumerate(rs[self.n_fixed_rows:]) if r not in ds]
        nb.valid = True
        self.h.setBasis(nb)
        kept = []
        for r, key in enumerate(self.keys):
            if r in ds:
                self.key_set.discard(key)
                self.age.pop(key, None)
            else:
                kept.append(key)
        self.keys = kept

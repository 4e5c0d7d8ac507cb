"""Driveline: engine, dry double clutch, two input shafts, synchronisers, gear pairs, wheels.

Bodies: engine (E), input shafts 1 and 2 (S1, S2), wheels with the vehicle mass
reflected (W). Rigid links (an engaged gear, a stuck clutch or synchroniser, the
vehicle held by brakes) merge bodies into clusters; each cluster is one rigid
inertia. A stuck link stays stuck while the torque it carries stays below its
static capacity; a slipping link transmits its kinetic capacity against the
slip and sticks when the slip changes sign within a step. That is the usual
stick-slip state machine; it cannot chatter because a link only sticks at a
zero crossing and only breaks free when the static capacity is exceeded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

# Bodies: clutch side of the engine (dual-mass flywheel secondary, clutch housing), input shafts, wheels with
# the vehicle, gearbox output (final drive, differential, inner ends of the half-shafts), engine crank with the
# flywheel primary. The springs between P and E (dual-mass flywheel) and between OUT and W (half-shafts) are
# torques from outside (plant/model.py), not links.
# (Final: compiled code reads them as constants, not from the module's dict at each use)
E: Final = 0
S1: Final = 1
S2: Final = 2
W: Final = 3
OUT: Final = 4
P: Final = 5
N_BODIES: Final = 6
GROUND: Final = N_BODIES


@dataclass
class Link:
    """A coupling between body a and body b with speed ratio: locked means w_a = ratio * w_b."""

    a: int
    b: int
    ratio: float = 1.0
    capacity: float = 0.0  # kinetic capacity when slipping (Nm, at body a)
    static_factor: float = 1.0  # static / kinetic friction
    rigid: bool = False  # an engaged gear: always locked, no capacity limit
    stuck: bool = False
    torque: float = 0.0  # torque transmitted from a to b, at body a (Nm)

    def slip(self, w: list[float]) -> float:
        wb = 0.0 if self.b == GROUND else w[self.b]
        return w[self.a] - self.ratio * wb

    @property
    def locked(self) -> bool:
        return self.rigid or self.stuck


class Driveline:
    """Integrates body speeds one fixed step at a time with stick-slip links."""

    def __init__(self, inertias: list[float]) -> None:
        self.J = list(inertias)
        self.w = [0.0] * len(self.J)
        self.n = len(self.J)
        self._cache: dict = {}
        # the last clusters per cut link (index 0: none cut, j + 1: links[j] cut) and the links' state they were
        # made for (the link objects, locked or not, their ratios): most steps repeat it, and comparing is cheaper
        # than building the memo's key (no allocation)
        self._last: list[tuple[list[Link], list[bool], list[float], tuple[list[int], list[float]]]] = []
        self._inertia: list[float] = []  # per cluster root: its inertia, for the clusters of _inertia_of
        self._inertia_of: list[int] | None = None

    def _clusters(self, links: list[Link], skip: Link | None = None) -> tuple[list[int], list[float]]:
        """Union the locked links (but `skip`): per body its cluster root and speed factor w_body = k * w_root.

        Memoised on the locked topology: it changes only at shifts and stick/slip transitions.
        """
        slot = 0
        if skip is not None:
            for j in range(len(links)):
                if links[j] is skip:
                    slot = j + 1
                    break
        while len(self._last) <= slot:
            self._last.append(([], [], [], ([], [])))
        prev, prev_locked, prev_ratio, last_hit = self._last[slot]
        same = len(prev) == len(links)
        if same:
            for j in range(len(links)):
                ln = links[j]
                locked = ln.rigid or ln.stuck
                if ln is not prev[j] or locked != prev_locked[j] or (locked and ln.ratio != prev_ratio[j]):
                    same = False
                    break
        if same:
            return last_hit
        key = tuple((ln.a, ln.b, ln.ratio) for ln in links if (ln.rigid or ln.stuck) and ln is not skip)
        hit = self._cache.get(key)
        if hit is None:
            hit = self._cache[key] = self._union([ln for ln in links if ln is not skip])
        self._last[slot] = (list(links), [ln.rigid or ln.stuck for ln in links], [ln.ratio for ln in links], hit)
        return hit

    def _union(self, links: list[Link]) -> tuple[list[int], list[float]]:
        n = self.n + 1  # the bodies and the ground
        parent = list(range(n))
        factor = [1.0] * n  # w_body = factor * w_parent

        def find(i: int) -> tuple[int, float]:
            k = 1.0
            while parent[i] != i:
                k *= factor[i]
                i = parent[i]
            return i, k

        for ln in links:
            if not ln.locked:
                continue
            ra, ka = find(ln.a)
            rb, kb = find(ln.b)
            if ra == rb:
                continue
            # w_a = ratio * w_b  ->  ka w_ra = ratio kb w_rb
            if rb == GROUND:
                parent[ra], factor[ra] = rb, 0.0
            else:
                parent[ra], factor[ra] = rb, ln.ratio * kb / ka
        roots, ks = [], []
        for i in range(n):
            r, k = find(i)
            roots.append(r)
            ks.append(k)
        return roots, ks

    def _accelerations(self, links: list[Link], tau: list[float]) -> tuple[list[float], list[float]]:
        roots, ks = self._clusters(links)
        t = list(tau)
        t.append(0.0)
        for ln in links:  # slipping links act as a pair of torques
            if ln.locked:
                continue
            if ln.torque != 0.0:
                t[ln.a] = t[ln.a] - ln.torque  # (x[i] -= y on a list is a generic, boxed op in compiled code)
                if ln.b != GROUND:
                    t[ln.b] = t[ln.b] + ln.torque * ln.ratio
        # per cluster root (a body or the ground): its inertia and torque, summed in body order (as a dict did);
        # the inertias depend on the clusters alone: summed again only when they change (a new memo entry)
        n = self.n
        J = self.J
        if roots is not self._inertia_of:
            j_c = [0.0] * (n + 1)
            for i in range(n):
                k = ks[i]
                r = roots[i]
                j_c[r] = j_c[r] + J[i] * k * k
            self._inertia, self._inertia_of = j_c, roots
        j_c = self._inertia
        t_c = [0.0] * (n + 1)
        for i in range(n):
            r = roots[i]
            t_c[r] = t_c[r] + t[i] * ks[i]
        acc = [0.0] * n
        for i in range(n):
            r = roots[i]
            if r != GROUND and j_c[r] != 0.0:
                acc[i] = ks[i] * t_c[r] / j_c[r]
        return acc, t

    def step(self, h: float, tau: list[float], links: list[Link]) -> None:
        """Advance speeds by h with external torques tau (one per body) and the given links."""
        w = self.w
        for ln in links:
            if not (ln.rigid or ln.stuck):
                s = ln.slip(w)
                ln.torque = ln.capacity * math.copysign(1.0, s) if s != 0.0 else 0.0
        for _ in range(len(links) + 1):
            acc, t = self._accelerations(links, tau)
            broke = None
            worst = 1.0
            for ln in links:
                if not ln.stuck:
                    continue
                carried = self._carried(ln, links, acc, t)
                limit = ln.capacity * ln.static_factor
                ratio = abs(carried) / limit if limit > 0 else math.inf
                ln.torque = carried
                if ratio > worst:
                    worst, broke = ratio, ln
            if broke is None:
                break
            broke.stuck = False  # breaks free: slides with kinetic capacity in the direction it was loaded
            broke.torque = broke.capacity * math.copysign(1.0, broke.torque)
        for ln in links:
            if ln.rigid:
                ln.torque = self._carried(ln, links, acc, t)
        w_old = list(self.w)
        self.w = [self.w[i] + h * acc[i] for i in range(self.n)]
        # stick where a slipping link's slip changed sign during the step
        for ln in links:
            if ln.locked or ln.capacity <= 0.0:
                continue
            before, after = ln.slip(w_old), ln.slip(self.w)
            if before * after < 0.0 or (after == 0.0 and before != 0.0):
                ln.stuck = True
                if self._would_tie_up(links):
                    ln.stuck = False
                    continue
                self._project(links)

    def _carried(self, ln: Link, links: list[Link], acc: list[float], t: list[float]) -> float:
        """Torque from a to b through a locked link, at body a.

        Cut the link: the bodies still connected to `a` without it form one side;
        the link supplies what that side's torques do not (sum of J*acc - t), with
        the torques of other locked links leaving the side accounted recursively
        (the graph is a tree).
        """
        roots, ks = self._clusters(links, skip=ln)
        side = roots[ln.a] if ln.a != GROUND else None
        if side is None:
            return 0.0
        ka = ks[ln.a]
        total = 0.0
        for i in range(self.n):
            if roots[i] == side:
                total += (t[i] - self.J[i] * acc[i]) * ks[i]
        return total / ka if ka != 0.0 else 0.0

    def _would_tie_up(self, links: list[Link]) -> bool:
        """True if the locked links form a loop with inconsistent ratios (a tie-up)."""
        roots, ks = self._clusters(links)
        for ln in links:
            if not ln.locked or ln.b == GROUND:
                continue
            if roots[ln.a] == roots[ln.b] and abs(ks[ln.a] - ln.ratio * ks[ln.b]) > 1e-9 * max(1.0, abs(ks[ln.a])):
                return True
        return False

    def _project(self, links: list[Link]) -> None:
        """Merge speeds of newly rigid clusters, conserving angular momentum."""
        roots, ks = self._clusters(links)
        groups: dict[int, list[int]] = {}
        for i in range(self.n):
            groups.setdefault(roots[i], []).append(i)
        for r, members in groups.items():
            if r == GROUND:
                for i in members:
                    self.w[i] = 0.0
                continue
            num = sum(self.J[i] * ks[i] * self.w[i] for i in members)
            den = sum(self.J[i] * ks[i] * ks[i] for i in members)
            if den > 0.0:
                w_root = num / den
                for i in members:
                    self.w[i] = ks[i] * w_root

"""Animal body plans (quadruped, biped, bird, snake, fish) and :func:`build_creature`."""

from __future__ import annotations

import math
from typing import Callable, Dict, Optional

import numpy as np

from fourd.data.synthetic.config import SyntheticConfig
from fourd.data.synthetic.rig import Creature, _finish, _Rig, _unit

# --------------------------------------------------------------------------------------------- body plans
def _head(rig: _Rig, u, parent: str, base, direction, neck_len, neck_r, head_r, snout_len, ears: bool):
    """Neck, head, snout (and maybe ears or horns) from ``base`` along ``direction``."""
    rig.joint("neck", base, parent)
    head = base + neck_len * _unit(direction)
    rig.joint("head", head, "neck")
    tip = head + (head_r * 0.4 + snout_len) * _unit((0, -0.35, 1))
    rig.joint("head_end", tip, "head")
    rig.capsule("neck", base, head, neck_r, neck_r * 0.85)
    rig.ellipsoid("head", head, (head_r * 1.05, head_r * 0.9, head_r * 0.85))
    rig.capsule("head", head, tip, head_r * 0.62, head_r * u(0.3, 0.5))
    for sx in (1, -1):  # eyes
        rig.ellipsoid("head", head + np.array([sx * head_r * 0.55, head_r * 0.35, head_r * 0.45]),
                      (head_r * 0.22,) * 3)
    if ears:
        ear_len = head_r * u(0.4, 1.4)
        horn = u(0, 1) < 0.25
        for sx in (1, -1):
            a = head + np.array([sx * head_r * 0.5, head_r * 0.6, -head_r * 0.25])
            d = _unit((sx * u(0.2, 0.8), 1.0, -0.3 if not horn else 0.5))
            rig.capsule("head", a, a + ear_len * d, head_r * (0.28 if not horn else 0.2), head_r * 0.1)


def _tail(rig: _Rig, parent: str, start, direction, length, r0, r1, n: int, curl: float):
    rig.joint("tail0", start, parent)
    pts = [np.asarray(start, float)]
    d = _unit(direction)
    for i in range(n):
        c, s = math.cos(curl), math.sin(curl)
        d = _unit((d[0], d[1] * c - d[2] * s, d[1] * s + d[2] * c))  # bend about x by curl per segment
        pts.append(pts[-1] + d * length / n)
        rig.joint(f"tail{i + 1}" if i + 1 < n else "tail_end", pts[-1], f"tail{i}")
    for i in range(n):
        ra, rb = r0 + (r1 - r0) * i / n, r0 + (r1 - r0) * (i + 1) / n
        rig.capsule(f"tail{i}", pts[i], pts[i + 1], ra, rb)
    rig.capsule(parent, rig.p(parent), start, r0 * 1.3, r0)


def _leg(rig: _Rig, prefix: str, parent: str, hip, knee, ankle, toe, r: float, paw: float):
    rig.joint(f"{prefix}hip", hip, parent)
    rig.joint(f"{prefix}knee", knee, f"{prefix}hip")
    rig.joint(f"{prefix}ankle", ankle, f"{prefix}knee")
    rig.joint(f"{prefix}toe", toe, f"{prefix}ankle")
    rig.capsule(f"{prefix}hip", hip, knee, r * 1.35, r)
    rig.capsule(f"{prefix}knee", knee, ankle, r, r * 0.8)
    rig.capsule(f"{prefix}ankle", ankle, toe, r * 0.8, r * 0.85)
    rig.ellipsoid(f"{prefix}ankle", toe, (r * 1.3 * paw, r * 0.6, r * 1.0 * paw))


def _plan_quadruped(rig: _Rig, u, s: float):
    body_len, body_r = s * u(0.55, 1.0), s * u(0.11, 0.18)
    leg_h, leg_r = s * u(0.3, 0.62), body_r * u(0.28, 0.42)
    H = leg_h + body_r * 0.5
    chest_f = u(0.95, 1.25)
    rig.joint("root", (0, H, -body_len / 2), None)
    rig.joint("spine", (0, H + body_r * u(-0.1, 0.1), 0), "root")
    rig.joint("chest", (0, H + body_r * u(0.0, 0.3), body_len / 2), "spine")
    root, spine, chest = rig.p("root"), rig.p("spine"), rig.p("chest")
    rig.capsule("root", root, spine, body_r * u(0.85, 1.0), body_r)
    rig.capsule("spine", spine, chest, body_r, body_r * chest_f)
    rig.ellipsoid("root", root - (0, 0, body_r * 0.15), (body_r * 1.1, body_r, body_r))
    rig.ellipsoid("chest", chest, (body_r * chest_f, body_r * chest_f * 1.05, body_r * chest_f))
    neck_base = chest + np.array([0, body_r * 0.5, body_r * 0.45])
    ang = math.radians(u(25, 65))
    _head(rig, u, "chest", neck_base, (0, math.sin(ang), math.cos(ang)), s * u(0.12, 0.4), body_r * u(0.45, 0.7),
          body_r * u(0.6, 0.95), body_r * u(0.3, 1.4), ears=True)
    rig.capsule("chest", chest, neck_base, body_r * 0.8 * chest_f, body_r * 0.55)
    droop = math.radians(u(-25, 35))
    _tail(rig, "root", root + np.array([0, body_r * 0.3, -body_r * 0.8]), (0, math.sin(droop), -math.cos(droop)),
          s * u(0.1, 0.7), body_r * u(0.15, 0.35), body_r * u(0.06, 0.15), 3, math.radians(u(-15, 15)))
    for pre, parent, z, kz, az in (("f", "chest", body_len / 2 - body_r * 0.2, -0.03, 0.02),
                                   ("h", "root", -body_len / 2 + body_r * 0.2, 0.1, -0.14)):
        for side, sx in (("_l", 1), ("_r", -1)):
            hip = np.array([sx * body_r * 0.6, leg_h, z])
            knee = hip + leg_h * np.array([0, -0.45, kz])
            ankle = knee + leg_h * np.array([0, -0.43, az])
            toe = np.array([hip[0], leg_r * 0.55, ankle[2] + leg_r * 1.2])
            _leg(rig, pre + side[1:] + "_", parent, hip, knee, ankle, toe, leg_r * (1.1 if pre == "h" else 1.0),
                 u(0.9, 1.3))


def _plan_biped(rig: _Rig, u, s: float):
    body_r, leg_h = s * u(0.11, 0.18), s * u(0.35, 0.7)
    torso_len, tilt = s * u(0.25, 0.5), math.radians(u(15, 70))
    rig.joint("root", (0, leg_h + body_r * 0.3, 0), None)
    root = rig.p("root")
    d = np.array([0, math.sin(tilt), math.cos(tilt)])
    rig.joint("spine", root + d * torso_len * 0.5, "root")
    rig.joint("chest", root + d * torso_len, "spine")
    spine, chest = rig.p("spine"), rig.p("chest")
    rig.ellipsoid("root", root, (body_r * 1.15, body_r * 1.05, body_r * 1.1), axis=d)
    rig.capsule("root", root, spine, body_r * 1.05, body_r)
    rig.capsule("spine", spine, chest, body_r, body_r * u(0.75, 1.05))
    neck_base = chest + d * body_r * 0.5
    ang = math.radians(u(10, 60))
    _head(rig, u, "chest", neck_base, (0, math.sin(ang), math.cos(ang)), s * u(0.08, 0.35), body_r * u(0.45, 0.7),
          body_r * u(0.6, 1.0), body_r * u(0.2, 1.6), ears=u(0, 1) < 0.6)
    droop = math.radians(u(-30, 10))
    _tail(rig, "root", root + np.array([0, 0, -body_r * 0.8]), (0, math.sin(droop), -math.cos(droop)),
          s * u(0.15, 0.9), body_r * u(0.35, 0.6), body_r * u(0.06, 0.15), 4, math.radians(u(-8, 12)))
    leg_r = body_r * u(0.3, 0.45)
    arm_len, arm_r = s * u(0.12, 0.4), body_r * u(0.15, 0.3)
    for side, sx in (("l", 1), ("r", -1)):
        hip = np.array([sx * body_r * 0.65, leg_h, 0])
        knee = hip + leg_h * np.array([0, -0.45, 0.14])
        ankle = knee + leg_h * np.array([0, -0.45, -0.18])
        toe = np.array([hip[0], leg_r * 0.5, ankle[2] + leg_r * 2.4])
        _leg(rig, f"{side}_", "root", hip, knee, ankle, toe, leg_r * 1.2, u(1.0, 1.5))
        sh = chest + np.array([sx * body_r * 0.75, -body_r * 0.35, body_r * 0.1])
        el = sh + arm_len * 0.5 * _unit((sx * 0.25, -0.8, 0.45))
        ha = el + arm_len * 0.5 * _unit((0, -0.2, 1.0))
        rig.joint(f"shoulder_{side}", sh, "chest")
        rig.joint(f"elbow_{side}", el, f"shoulder_{side}")
        rig.joint(f"hand_{side}", ha, f"elbow_{side}")
        rig.capsule(f"shoulder_{side}", sh, el, arm_r * 1.2, arm_r)
        rig.capsule(f"elbow_{side}", el, ha, arm_r, arm_r * 0.8)
        rig.ellipsoid(f"elbow_{side}", ha, (arm_r * 1.2, arm_r * 0.8, arm_r * 1.1))


def _plan_bird(rig: _Rig, u, s: float):
    bl = s * u(0.22, 0.4)  # body half-length
    bw, bh = bl * u(0.45, 0.65), bl * u(0.5, 0.7)
    leg_h = s * u(0.1, 0.3)
    rig.joint("root", (0, leg_h + bh * 0.7, 0), None)
    root = rig.p("root")
    tilt = math.radians(u(0, 25))
    rig.ellipsoid("root", root, (bl, bh, bw), axis=(0, math.sin(tilt), math.cos(tilt)))
    neck_base = root + np.array([0, bh * 0.55, bl * 0.65])
    ang = math.radians(u(55, 85))
    rig.joint("neck", neck_base, "root")
    head_r = bh * u(0.4, 0.6)
    head = neck_base + s * u(0.06, 0.25) * np.array([0, math.sin(ang), math.cos(ang)])
    rig.joint("head", head, "neck")
    beak_tip = head + head_r * u(1.2, 2.8) * _unit((0, u(-0.5, 0.0), 1))
    rig.joint("head_end", beak_tip, "head")
    rig.capsule("root", root, neck_base, bh * 0.55, bh * 0.35)
    rig.capsule("neck", neck_base, head, bh * 0.35, head_r * 0.7)
    rig.ellipsoid("head", head, (head_r * 1.1, head_r, head_r * 0.9))
    rig.capsule("head", head + _unit(beak_tip - head) * head_r * 0.6, beak_tip, head_r * 0.4, head_r * 0.06)
    for sx in (1, -1):
        rig.ellipsoid("head", head + np.array([sx * head_r * 0.7, head_r * 0.3, head_r * 0.3]), (head_r * 0.22,) * 3)
    tail = root + np.array([0, bh * 0.25, -bl * 0.85])
    rig.joint("tail0", tail, "root")
    tail_len = bl * u(0.5, 1.3)
    td = _unit((0, math.sin(math.radians(u(-5, 25))), -1))
    rig.joint("tail_end", tail + td * tail_len, "tail0")
    rig.ellipsoid("tail0", tail + td * tail_len * 0.5, (tail_len * 0.55, bh * 0.1, bw * u(0.5, 0.9)), axis=td)
    span, chord, thick = s * u(0.35, 0.8), bl * u(0.45, 0.8), bh * 0.1
    droop = math.radians(u(5, 25))
    for side, sx in (("l", 1), ("r", -1)):
        sh = root + np.array([sx * bw * 0.75, bh * 0.35, bl * 0.2])
        pts = [sh]
        for frac, back in ((0.35, 0.0), (0.35, -0.08), (0.3, -0.25)):
            pts.append(pts[-1] + span * frac * _unit((sx * math.cos(droop), -math.sin(droop), back)))
        names = [f"shoulder_{side}", f"elbow_{side}", f"wrist_{side}", f"wingtip_{side}"]
        parent = "root"
        for nm, pt in zip(names, pts):
            rig.joint(nm, pt, parent)
            parent = nm
        for i, c in enumerate((1.0, 0.85, 0.55)):
            a, b = pts[i], pts[i + 1]
            length = np.linalg.norm(b - a)
            rig.ellipsoid(names[i], (a + b) / 2 - np.array([0, 0, chord * c * 0.3]),
                          (length * 0.62, thick, chord * c * 0.6), axis=b - a)
        hip = root + np.array([sx * bw * 0.35, -bh * 0.55, bl * 0.05])
        knee = hip + leg_h * np.array([0, -0.5, -0.2])
        ankle = knee + leg_h * np.array([0, -0.55, 0.12])
        ankle[1] = max(ankle[1], leg_h * 0.1)
        rig.joint(f"{side}_hip", hip, "root")
        rig.joint(f"{side}_knee", knee, f"{side}_hip")
        rig.joint(f"{side}_ankle", ankle, f"{side}_knee")
        toe_len, leg_r = leg_h * u(0.5, 0.8), bh * 0.09
        toe = np.array([ankle[0], leg_r, ankle[2] + toe_len])
        rig.joint(f"{side}_toe", toe, f"{side}_ankle")
        rig.capsule(f"{side}_hip", hip, knee, leg_r * 2.2, leg_r * 1.2)
        rig.capsule(f"{side}_knee", knee, ankle, leg_r, leg_r)
        for dx in (-0.5, 0.0, 0.5):
            rig.capsule(f"{side}_ankle", ankle, np.array([ankle[0] + dx * toe_len, leg_r, toe[2] - abs(dx) * toe_len * 0.4]),
                        leg_r, leg_r * 0.7)
        rig.capsule(f"{side}_ankle", ankle, np.array([ankle[0], leg_r, ankle[2] - toe_len * 0.4]), leg_r, leg_r * 0.7)


def _plan_snake(rig: _Rig, u, s: float, n_min: int = 10, n_max: int = 16):
    length = s * u(1.2, 2.5)
    r = length * u(0.025, 0.045)
    n = int(u(n_min, n_max + 1))
    seg = length / n
    head_len = r * u(2.2, 3.2)
    rig.joint("root", (0, r, 0), None)
    rig.joint("head", (0, r, seg * 0.35), "root")
    rig.joint("head_end", (0, r, seg * 0.35 + head_len), "head")
    head = rig.p("head")
    rig.ellipsoid("head", head + (0, 0, head_len * 0.45), (head_len * 0.6, r * 0.95, r * u(1.2, 1.6)))
    for sx in (1, -1):
        rig.ellipsoid("head", head + (sx * r * 0.9, r * 0.55, head_len * 0.6), (r * 0.3,) * 3)
    rig.capsule("head", rig.p("root"), head + (0, 0, head_len * 0.2), r * 0.85, r)
    prev, profile = "root", lambda t: 0.85 + 0.25 * math.sin(math.pi * min(t * 2.5, 1.0) / 2) - 0.95 * t ** 2
    for i in range(1, n + 1):
        name = f"seg{i}" if i < n else "tail_end"
        rig.joint(name, (0, r, -seg * i), prev)
        rig.capsule(prev, rig.p(prev), rig.p(name), r * profile((i - 1) / n), r * max(profile(i / n), 0.08))
        prev = name


def _plan_fish(rig: _Rig, u, s: float):
    L = s * u(0.5, 1.0)
    h = L * u(0.18, 0.36)
    w = h * u(0.35, 0.6)
    H = h * 0.6
    rig.joint("root", (0, H, 0), None)
    rig.joint("head", (0, H, 0.2 * L), "root")
    rig.joint("head_end", (0, H - h * 0.05, 0.42 * L), "head")
    rig.ellipsoid("root", (0, H, 0.0), (0.3 * L, h / 2, w / 2))
    rig.ellipsoid("head", (0, H - h * 0.03, 0.24 * L), (0.18 * L, h * 0.42, w * 0.44))
    for sx in (1, -1):
        rig.ellipsoid("head", (sx * w * 0.33, H + h * 0.08, 0.3 * L), (h * 0.07,) * 3)
    prev, zs, hs = "root", (-0.14, -0.27, -0.38, -0.46), (0.42, 0.3, 0.18, 0.1)
    for i, (z, hh) in enumerate(zip(zs, hs)):
        name = f"tail{i}"
        rig.joint(name, (0, H, z * L), prev)
        prev = name
    for i in range(3):
        a, b = rig.p(f"tail{i}"), rig.p(f"tail{i + 1}")
        rig.ellipsoid(f"tail{i}", (a + b) / 2, (np.linalg.norm(b - a) * 0.85, h * hs[i], w * hs[i] * 0.9))
    fin_len, fin_thick, fork = L * u(0.15, 0.3), h * 0.05, math.radians(u(20, 45))
    tip = rig.p("tail3")
    rig.joint("tail_end", tip + (0, 0, -fin_len), "tail3")
    for sy in (1, -1):
        ax = np.array([0, sy * math.sin(fork), -math.cos(fork)])
        rig.ellipsoid("tail3", tip + ax * fin_len * 0.5, (fin_len * 0.6, fin_thick, h * 0.14), axis=ax, up=(1, 0, 0))
    dors = math.radians(u(35, 65))
    ax = np.array([0, math.sin(dors), -math.cos(dors)])
    rig.ellipsoid("root", (0, H + h * 0.42, -0.02 * L) + ax * h * 0.2, (h * u(0.25, 0.45), fin_thick, 0.1 * L),
                  axis=ax, up=(1, 0, 0))
    for side, sx in (("l", 1), ("r", -1)):
        p = np.array([sx * w * 0.4, H - h * 0.18, 0.12 * L])
        rig.joint(f"pfin_{side}", p, "root")
        ax = _unit((sx * 0.8, -0.4, -0.5))
        rig.ellipsoid(f"pfin_{side}", p + ax * L * 0.07, (L * 0.09, fin_thick, L * 0.05), axis=ax)


_PLANS: Dict[str, Callable] = {
    "quadruped": _plan_quadruped, "biped": _plan_biped, "bird": _plan_bird, "snake": _plan_snake, "fish": _plan_fish,
}


def _uniform(rng: np.random.Generator):
    return lambda lo, hi: float(rng.uniform(lo, hi))


def build_creature(plan: str, identity_seed, *, cfg: Optional[SyntheticConfig] = None,
                   name: Optional[str] = None) -> Creature:
    """Build one animal identity of body plan ``plan``; ``identity_seed`` is anything numpy's SeedSequence takes."""
    if plan not in _PLANS:
        raise ValueError(f"plan must be one of {list(_PLANS)}, got {plan!r}")
    cfg = cfg or SyntheticConfig()
    rng = np.random.default_rng(identity_seed)
    u = _uniform(rng)
    scale = u(cfg.min_scale, cfg.max_scale)
    target_rng = np.random.default_rng(rng.integers(2**63))
    rig = _Rig()
    _PLANS[plan](rig, u, scale)
    span = cfg.max_vertices - cfg.min_vertices
    target = int(target_rng.uniform(cfg.min_vertices + 0.25 * span, cfg.max_vertices - 0.25 * span))
    return _finish(rig, name or plan, plan, scale, target, cfg.min_vertices, cfg.max_vertices, cfg)

"""Animal motion families per body plan and :func:`animate`."""

from __future__ import annotations

import math
from typing import List, Optional, Sequence

import numpy as np

from fourd.data.synthetic.config import PLAN_MOTIONS, SyntheticConfig
from fourd.data.synthetic.creatures import _uniform
from fourd.data.synthetic.posing import Animation, _Motion, _Pose, _pose_sequence
from fourd.data.synthetic.rig import Creature


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _jump_profile(tn: np.ndarray, start: float, end: float):
    """(crouch (T,), flight fraction s in [0,1] (T,), airborne mask) for one jump over normalised time tn."""
    crouch = np.exp(-(((tn - (start - 0.08)) / 0.07) ** 2)) + np.exp(-(((tn - (end + 0.06)) / 0.06) ** 2))
    s = np.clip((tn - start) / (end - start), 0, 1)
    air = (tn > start) & (tn < end)
    return crouch, s, air


def _legs_gait(pose: _Pose, legs: Sequence[str], offsets: Sequence[float], phase, A, K, extra_pitch=0.0):
    for leg, off in zip(legs, offsets):
        ph = phase + 2 * np.pi * off
        pose.add(f"{leg}hip", pitch=-A * np.sin(ph) + extra_pitch)
        bend = K * np.maximum(0.0, np.cos(ph)) ** 1.5
        pose.add(f"{leg}knee", pitch=bend)
        pose.add(f"{leg}ankle", pitch=-0.6 * bend)


def _tail_wag(pose: _Pose, phase, amp, lift=0.0):
    for i in range(6):
        pose.add(f"tail{i}", yaw=amp * np.sin(phase - 0.7 * i), pitch=lift)


def _motion_quadruped(c: Creature, motion: str, T: int, dt: float, rng, sf: float, af: float) -> _Motion:
    u = _uniform(rng)
    t = np.arange(T) * dt
    pose = _Pose(c, T)
    leg_h = float(c.joints[c.index("fl_hip"), 1])
    legs = ["fl_", "fr_", "hl_", "hr_"]
    ph0 = u(0, 2 * np.pi)
    f_scale = 1.0 / math.sqrt(max(leg_h, 0.1) / 0.45)
    yaw_rate = u(-0.25, 0.25)
    speed = np.zeros(T)
    lift = np.zeros(T)
    offset = np.zeros((T, 3))
    tail_amp, tail_lift = 0.25 * af, u(-0.1, 0.3)
    if motion in ("walk", "turn", "trot", "gallop"):
        f, A, K, offs = {
            "walk": (1.0, 0.32, 0.7, (0.25, 0.75, 0.0, 0.5)),
            "turn": (0.9, 0.3, 0.7, (0.25, 0.75, 0.0, 0.5)),
            "trot": (1.7, 0.42, 1.0, (0.0, 0.5, 0.5, 0.0)),
            "gallop": (2.4, 0.6, 1.3, (0.5, 0.6, 0.0, 0.1)),
        }[motion]
        f *= sf * f_scale
        A *= af
        phase = 2 * np.pi * f * t + ph0
        _legs_gait(pose, legs, offs, phase, A, K * af)
        speed[:] = 2.0 * leg_h * math.sin(A) * f * (1.2 if motion == "gallop" else 1.0)
        if motion == "turn":
            yaw_rate = rng.choice([-1, 1]) * u(0.8, 1.6)
            pose.add("spine", yaw=0.25 * np.sign(yaw_rate))
            pose.add("neck", yaw=0.35 * np.sign(yaw_rate))
        if motion == "gallop":
            pose.add("spine", pitch=0.12 * af * np.sin(phase))
            pose.add("chest", pitch=-0.12 * af * np.sin(phase))
            pose.add("neck", pitch=0.15 * np.sin(phase + 0.5))
            lift = 0.08 * leg_h * np.maximum(0, np.sin(phase + 1.0))
        else:
            pose.add("neck", pitch=0.06 * np.sin(2 * phase))
            pose.add("root", roll=0.03 * af * np.sin(phase))
            if motion == "trot":
                lift = 0.03 * leg_h * np.abs(np.sin(2 * phase))
        _tail_wag(pose, phase, tail_amp * 0.6, tail_lift)
    elif motion == "jump":
        tn = t / max(t[-1], 1e-6)
        start = u(0.3, 0.45)
        end = start + u(0.25, 0.4)
        crouch, s, air = _jump_profile(tn, start, end)
        height = leg_h * u(0.4, 1.1) * af
        lift = height * 4 * s * (1 - s)
        speed = np.where(air, leg_h * u(2.0, 4.0) / max((end - start) * t[-1], dt), 0.0)
        for leg in legs:
            front = leg[0] == "f"
            pose.add(f"{leg}hip", pitch=-0.4 * crouch * (1 if front else -1) + air * s * (-0.6 if front else 0.0)
                     + air * (1 - s) * (0.0 if front else 0.6))
            pose.add(f"{leg}knee", pitch=0.9 * crouch + 0.9 * air)
            pose.add(f"{leg}ankle", pitch=-0.5 * crouch - 0.4 * air)
        pose.add("spine", pitch=0.15 * crouch - 0.1 * air)
        pose.add("neck", pitch=0.2 * crouch - 0.2 * air)
        _tail_wag(pose, 2 * np.pi * 0.5 * t, 0.1, tail_lift + 0.4 * air)
    elif motion == "idle":
        f = 0.35 * sf
        phase = 2 * np.pi * f * t + ph0
        pose.add("neck", yaw=0.5 * af * np.sin(phase), pitch=0.25 * af * np.sin(0.7 * phase + 1.0))
        pose.add("head", roll=0.15 * np.sin(1.3 * phase))
        pose.add("spine", pitch=0.03 * np.sin(4 * phase))
        pose.add("root", roll=0.04 * np.sin(phase))
        for leg in legs:
            pose.add(f"{leg}hip", roll=-0.04 * np.sin(phase))
        _tail_wag(pose, 2 * np.pi * 1.2 * sf * t, tail_amp * 1.5, tail_lift)
        yaw_rate = 0.0
    else:
        raise ValueError(f"unknown quadruped motion {motion!r}")
    heading = yaw_rate * t
    return _Motion(pose.angles, heading, speed, lift, True, offset)


def _motion_biped(c: Creature, motion: str, T: int, dt: float, rng, sf: float, af: float) -> _Motion:
    u = _uniform(rng)
    t = np.arange(T) * dt
    pose = _Pose(c, T)
    leg_h = float(c.joints[c.index("l_hip"), 1])
    ph0 = u(0, 2 * np.pi)
    f_scale = 1.0 / math.sqrt(max(leg_h, 0.1) / 0.5)
    speed, lift = np.zeros(T), np.zeros(T)
    yaw_rate = u(-0.3, 0.3)
    if motion in ("walk", "run"):
        f, A, K = (0.9, 0.4, 0.9) if motion == "walk" else (1.6, 0.7, 1.4)
        f *= sf * f_scale
        A *= af
        phase = 2 * np.pi * f * t + ph0
        _legs_gait(pose, ["l_", "r_"], (0.0, 0.5), phase, A, K * af)
        speed[:] = 2.0 * leg_h * math.sin(A) * f * (1.3 if motion == "run" else 1.0)
        for side, sgn in (("l", 1), ("r", -1)):
            pose.add(f"shoulder_{side}", pitch=0.4 * af * sgn * np.sin(phase))
        pose.add("root", yaw=0.08 * np.sin(phase), pitch=0.15 if motion == "run" else 0.03)
        pose.add("chest", yaw=-0.1 * np.sin(phase))
        pose.add("neck", pitch=-0.1 * np.sin(2 * phase) - (0.15 if motion == "run" else 0.0))
        _tail_wag(pose, phase, 0.15 * af, 0.05 * np.sin(2 * phase))
        if motion == "run":
            lift = 0.06 * leg_h * np.maximum(0, np.sin(2 * phase))
    elif motion == "jump":
        tn = t / max(t[-1], 1e-6)
        start = u(0.3, 0.45)
        end = start + u(0.25, 0.4)
        crouch, s, air = _jump_profile(tn, start, end)
        lift = leg_h * u(0.3, 0.8) * af * 4 * s * (1 - s)
        speed = np.where(air, leg_h * u(0.0, 3.0) / max((end - start) * t[-1], dt), 0.0)
        for leg in ("l_", "r_"):
            pose.add(f"{leg}hip", pitch=-0.6 * crouch - 0.3 * air)
            pose.add(f"{leg}knee", pitch=1.1 * crouch + 0.5 * air)
            pose.add(f"{leg}ankle", pitch=-0.5 * crouch + 0.3 * air)
        for side in ("l", "r"):
            pose.add(f"shoulder_{side}", pitch=0.6 * crouch - 1.2 * air)
        pose.add("root", pitch=0.25 * crouch)
        _tail_wag(pose, 2 * np.pi * t, 0.05, -0.3 * crouch + 0.2 * air)
        yaw_rate = 0.0
    elif motion in ("wave", "idle"):
        f = (1.4 if motion == "wave" else 0.35) * sf
        phase = 2 * np.pi * f * t + ph0
        ramp = _smoothstep(t / max(0.25 * t[-1], dt))
        if motion == "wave":
            side, sx = ("l", 1) if u(0, 1) < 0.5 else ("r", -1)
            pose.add(f"shoulder_{side}", pitch=-1.6 * ramp, roll=sx * 0.6 * ramp)
            pose.add(f"elbow_{side}", roll=sx * (0.5 * af * np.sin(phase)) * ramp, pitch=-0.5 * ramp)
            pose.add("neck", roll=-sx * 0.15 * ramp, yaw=sx * 0.3 * ramp)
        else:
            pose.add("neck", yaw=0.5 * af * np.sin(phase), pitch=0.2 * np.sin(0.6 * phase))
            for side in ("l", "r"):
                pose.add(f"shoulder_{side}", pitch=0.15 * np.sin(2 * phase))
        pose.add("spine", pitch=0.03 * np.sin(3 * phase))
        _tail_wag(pose, 2 * np.pi * 0.6 * sf * t, 0.2 * af)
        yaw_rate = 0.0
    else:
        raise ValueError(f"unknown biped motion {motion!r}")
    return _Motion(pose.angles, yaw_rate * t, speed, lift, True)


def _wings(pose: _Pose, roll_l, roll_r=None, yaw=0.0, elbow=0.0, wrist=0.0):
    roll_r = roll_l if roll_r is None else roll_r
    for side, sx, roll in (("l", 1, roll_l), ("r", -1, roll_r)):
        pose.add(f"shoulder_{side}", roll=sx * roll, yaw=sx * yaw)
        pose.add(f"elbow_{side}", roll=sx * elbow, yaw=sx * 0.5 * yaw)
        pose.add(f"wrist_{side}", roll=sx * wrist)


def _motion_bird(c: Creature, motion: str, T: int, dt: float, rng, sf: float, af: float) -> _Motion:
    u = _uniform(rng)
    t = np.arange(T) * dt
    pose = _Pose(c, T)
    span = float(np.linalg.norm(c.joints[c.index("wingtip_l")] - c.joints[c.index("shoulder_l")]))
    ph0 = u(0, 2 * np.pi)
    speed, lift = np.zeros(T), np.zeros(T)
    yaw_rate, clamp = 0.0, True
    if motion == "flap":
        f = 3.0 * sf / math.sqrt(max(span, 0.2) / 0.5)
        phase = 2 * np.pi * f * t + ph0
        A = 0.85 * af
        _wings(pose, A * np.sin(phase) + 0.2, elbow=0.35 * A * np.sin(phase - 0.6), wrist=0.3 * A * np.sin(phase - 1.2),
               yaw=0.15 * np.cos(phase))
        for side in ("l", "r"):
            pose.add(f"{side}_hip", pitch=0.9)
            pose.add(f"{side}_knee", pitch=0.8)
        pose.add("root", pitch=-0.1 - 0.05 * np.sin(phase))
        pose.add("tail0", pitch=0.1 * np.sin(phase))
        clamp = False
        lift = span * 0.6 + u(0.3, 1.0) * span * t + 0.05 * span * np.sin(phase + 1.5)
        speed[:] = u(1.0, 3.0) * span
        yaw_rate = u(-0.4, 0.4)
    elif motion == "glide":
        f = 0.5 * sf
        phase = 2 * np.pi * f * t + ph0
        yaw_rate = u(-0.9, 0.9)
        _wings(pose, 0.15 + 0.08 * af * np.sin(phase), wrist=0.1 * np.sin(phase + 1))
        for side in ("l", "r"):
            pose.add(f"{side}_hip", pitch=1.0)
            pose.add(f"{side}_knee", pitch=0.8)
        pose.add("root", roll=-0.5 * yaw_rate + 0.05 * np.sin(phase), pitch=0.05 * np.sin(0.5 * phase))
        pose.add("tail0", yaw=-0.2 * yaw_rate)
        clamp = False
        lift = span * u(1.0, 2.0) - u(0.0, 0.3) * span * t
        speed[:] = u(2.0, 4.0) * span
    elif motion in ("hop", "peck"):
        fold = 0.5
        flutter = 0.1 * af * np.sin(2 * np.pi * 6 * sf * t + ph0)
        _wings(pose, -0.55 * fold + flutter, yaw=1.1 * fold, elbow=-0.5 * fold)
        if motion == "hop":
            f = 1.5 * sf
            cyc = (f * t + u(0, 1)) % 1.0
            air = cyc < 0.45
            s = np.clip(cyc / 0.45, 0, 1)
            lift = np.where(air, span * 0.35 * af * 4 * s * (1 - s), 0.0)
            crouch = np.exp(-(((cyc - 0.8) / 0.1) ** 2))
            for side in ("l", "r"):
                pose.add(f"{side}_hip", pitch=-0.4 * crouch + 0.3 * air)
                pose.add(f"{side}_knee", pitch=0.6 * crouch + 0.2 * air)
                pose.add(f"{side}_ankle", pitch=-0.4 * crouch)
            speed = np.where(air, u(0.3, 1.0) * span * f / 0.45, 0.0)
            pose.add("neck", pitch=0.2 * crouch)
            yaw_rate = u(-0.5, 0.5)
        else:
            f = 1.1 * sf
            peck = np.maximum(0.0, np.sin(2 * np.pi * f * t + ph0)) ** 3
            pose.add("root", pitch=0.45 * af * peck)
            pose.add("neck", pitch=0.7 * af * peck, yaw=0.3 * np.sin(0.5 * np.pi * f * t))
            pose.add("head", pitch=0.3 * peck)
            pose.add("tail0", pitch=-0.4 * peck)
    else:
        raise ValueError(f"unknown bird motion {motion!r}")
    return _Motion(pose.angles, yaw_rate * t, speed, lift, clamp)


def _chain(c: Creature, prefix: str) -> List[str]:
    names = [n for n in c.joint_names if n.startswith(prefix) and n[len(prefix):].isdigit()]
    return sorted(names, key=lambda n: int(n[len(prefix):]))


def _motion_snake(c: Creature, motion: str, T: int, dt: float, rng, sf: float, af: float) -> _Motion:
    u = _uniform(rng)
    t = np.arange(T) * dt
    pose = _Pose(c, T)
    segs = _chain(c, "seg")
    n = len(segs) + 1
    length = float(-c.joints[c.index("tail_end"), 2])
    ph0 = u(0, 2 * np.pi)
    speed, lift = np.zeros(T), np.zeros(T)
    yaw_rate = 0.0
    if motion == "slither":
        waves = u(1.2, 2.0)  # body wavelengths along the length
        f = u(0.6, 1.2) * sf
        A = 2 * np.pi * waves / n * 0.55 * af  # bend per joint
        phase = 2 * np.pi * f * t + ph0
        pose.add("root", yaw=0.5 * A * np.sin(phase))
        for i, nm in enumerate(segs, start=1):
            pose.add(nm, yaw=A * np.sin(phase - 2 * np.pi * waves * i / n))
        pose.add("head", yaw=-0.5 * A * np.sin(phase))
        speed[:] = 0.6 * length / waves * f
        yaw_rate = u(-0.3, 0.3)
    elif motion in ("coil", "rear"):
        ramp = _smoothstep(t / max(0.6 * t[-1], dt))
        if motion == "coil":
            total = u(1.3, 1.8) * np.pi * af
            prof = np.array([0.4 + 1.4 * i / n for i in range(1, n)])
            prof = prof / prof.sum() * total
            direction = 1.0 if u(0, 1) < 0.5 else -1.0
            for nm, b in zip(segs, prof):
                pose.add(nm, yaw=direction * b * ramp)
            yaw_rate = direction * 0.3 * ramp.mean()
        else:
            raise_ang = u(0.5, 0.9) * af
            k = min(3, len(segs))
            pose.add("root", pitch=-raise_ang * ramp)
            pose.add(segs[k - 1], pitch=raise_ang * ramp)
            strike = np.exp(-(((t / max(t[-1], dt)) - u(0.7, 0.85)) / 0.06) ** 2)
            pose.add("head", pitch=raise_ang * ramp * (1 - 0.3 * strike) + 0.2 * strike)
            pose.add("root", pitch=0.6 * raise_ang * strike)
            sway = 0.15 * np.sin(2 * np.pi * 0.8 * sf * t + ph0)
            for nm in segs[k:]:
                pose.add(nm, yaw=sway * ramp / max(1, len(segs) - k) * 4)
    else:
        raise ValueError(f"unknown snake motion {motion!r}")
    return _Motion(pose.angles, yaw_rate * t, speed, lift, True)


def _motion_fish(c: Creature, motion: str, T: int, dt: float, rng, sf: float, af: float) -> _Motion:
    u = _uniform(rng)
    t = np.arange(T) * dt
    pose = _Pose(c, T)
    L = float(c.joints[c.index("head_end"), 2] - c.joints[c.index("tail_end"), 2])
    tail = _chain(c, "tail")
    ph0 = u(0, 2 * np.pi)
    height = L * u(0.4, 1.2)
    yaw_rate = 0.0
    f = u(1.2, 2.2) * sf / math.sqrt(max(L, 0.2) / 0.7)
    A = 0.22 * af
    if motion == "dart":
        burst = 1.0 - _smoothstep((t / max(t[-1], dt) - 0.35) / 0.3)
        amp, fr = A * (0.4 + 1.1 * burst), f * (1 + 1.2 * burst)
        phase = 2 * np.pi * np.cumsum(fr) * dt + ph0
        speed = L * (0.6 + 3.0 * burst) * sf
    else:
        amp = np.full(T, A)
        phase = 2 * np.pi * f * t + ph0
        speed = np.full(T, L * 0.9 * f * 0.5)
    for i, nm in enumerate(tail):
        pose.add(nm, yaw=amp * (0.5 + 0.6 * i) * np.sin(phase - 0.9 * i))
    pose.add("root", yaw=-0.25 * amp * np.sin(phase + 0.5))
    pose.add("head", yaw=-0.15 * amp * np.sin(phase))
    for side, sx in (("l", 1), ("r", -1)):
        pose.add(f"pfin_{side}", roll=sx * 0.35 * np.sin(0.5 * phase + 1.0), yaw=sx * 0.2)
    if motion == "turn":
        tn = t / max(t[-1], dt)
        bend = np.exp(-(((tn - 0.4) / 0.2) ** 2))
        direction = 1.0 if u(0, 1) < 0.5 else -1.0
        for nm in tail:
            pose.add(nm, yaw=direction * 0.35 * af * bend)
        pose.add("head", yaw=-direction * 0.2 * bend)
        yaw_rate_t = -direction * u(1.5, 3.0) * bend
        heading = np.cumsum(yaw_rate_t) * dt
    else:
        heading = u(-0.2, 0.2) * t
    pose.add("root", pitch=0.05 * np.sin(0.3 * phase))
    lift = height + 0.03 * L * np.sin(0.25 * phase)
    return _Motion(pose.angles, heading, speed, lift, False)


_PLAN_MOTION_FNS = {
    "quadruped": _motion_quadruped, "biped": _motion_biped, "bird": _motion_bird,
    "snake": _motion_snake, "fish": _motion_fish,
}



def animate(creature: Creature, motion: str, num_frames: int, motion_seed, *,
            cfg: Optional[SyntheticConfig] = None) -> Animation:
    """Animate ``creature`` with motion family ``motion`` (see PLAN_MOTIONS) for ``num_frames`` frames."""
    cfg = cfg or SyntheticConfig()
    family = motion.rstrip("0123456789")
    if family not in PLAN_MOTIONS[creature.plan]:
        raise ValueError(f"motion {motion!r} is not one of {PLAN_MOTIONS[creature.plan]} ({creature.plan})")
    if num_frames < 1:
        raise ValueError(f"num_frames must be >= 1, got {num_frames}")
    rng = np.random.default_rng(motion_seed)
    sf = float(rng.uniform(1 - cfg.speed_jitter, 1 + cfg.speed_jitter))
    af = float(rng.uniform(1 - cfg.amplitude_jitter, 1 + cfg.amplitude_jitter))
    dt = 1.0 / cfg.fps
    m = _PLAN_MOTION_FNS[creature.plan](creature, family, num_frames, dt, rng, sf, af)
    return _pose_sequence(creature, m, dt)

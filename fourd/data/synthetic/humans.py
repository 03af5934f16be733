"""Humanoids: the one template mesh, per-subject body shapes and the D-FAUST-style motions."""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Dict, Optional

import numpy as np

from fourd.data.synthetic.config import SyntheticConfig
from fourd.data.synthetic.creatures import _uniform
from fourd.data.synthetic.posing import Animation, _Motion, _Pose, _pose_sequence
from fourd.data.synthetic.rig import Creature, _finish, _Rig, _unit


# ---------------------------------------------------------------------------------------------------- humans
#: canonical template skeleton (metres, A-pose, feet on y = 0, facing +z); (name, position, parent)
def _human_rig() -> _Rig:
    rig = _Rig()
    rig.joint("root", (0, 0.95, 0), None)
    rig.joint("spine", (0, 1.1, 0), "root")
    rig.joint("chest", (0, 1.3, 0), "spine")
    rig.joint("neck", (0, 1.5, 0), "chest")
    rig.joint("head", (0, 1.6, 0.01), "neck")
    rig.joint("head_end", (0, 1.8, 0.02), "head")
    rig.ellipsoid("root", (0, 0.95, 0), (0.11, 0.11, 0.16))
    rig.ellipsoid("spine", (0, 1.13, 0.0), (0.1, 0.13, 0.14))
    rig.ellipsoid("chest", (0, 1.32, 0.0), (0.11, 0.15, 0.17))
    rig.capsule("chest", (-0.15, 1.4, -0.01), (0.15, 1.4, -0.01), 0.065)
    rig.capsule("neck", (0, 1.42, 0), (0, 1.6, 0.01), 0.052, 0.048)
    rig.ellipsoid("head", (0, 1.69, 0.015), (0.1, 0.115, 0.08))
    rig.ellipsoid("head", (0, 1.67, 0.095), (0.03, 0.025, 0.02))  # nose
    a = math.radians(40)
    for side, sx in (("l", 1), ("r", -1)):
        hip, knee, ankle = np.array([sx * 0.09, 0.9, 0]), np.array([sx * 0.1, 0.5, 0.01]), np.array([sx * 0.1, 0.09, -0.02])
        toe = np.array([sx * 0.11, 0.03, 0.15])
        rig.joint(f"hip_{side}", hip, "root")
        rig.joint(f"knee_{side}", knee, f"hip_{side}")
        rig.joint(f"ankle_{side}", ankle, f"knee_{side}")
        rig.joint(f"toe_{side}", toe, f"ankle_{side}")
        rig.capsule(f"hip_{side}", hip, knee, 0.082, 0.055)
        rig.capsule(f"knee_{side}", knee, ankle, 0.052, 0.036)
        rig.ellipsoid(f"ankle_{side}", (sx * 0.105, 0.045, 0.05), (0.12, 0.04, 0.048))
        collar, shoulder = np.array([sx * 0.04, 1.43, -0.01]), np.array([sx * 0.18, 1.41, -0.01])
        d1 = np.array([sx * math.sin(a), -math.cos(a), 0])
        d2 = _unit((sx * math.sin(a), -math.cos(a), 0.05))
        elbow = shoulder + 0.28 * d1
        wrist = elbow + 0.25 * d2
        hand = wrist + 0.1 * d2
        rig.joint(f"collar_{side}", collar, "chest")
        rig.joint(f"shoulder_{side}", shoulder, f"collar_{side}")
        rig.joint(f"elbow_{side}", elbow, f"shoulder_{side}")
        rig.joint(f"wrist_{side}", wrist, f"elbow_{side}")
        rig.joint(f"hand_{side}", hand, f"wrist_{side}")
        rig.capsule(f"collar_{side}", collar, shoulder, 0.055, 0.055)
        rig.capsule(f"shoulder_{side}", shoulder, elbow, 0.05, 0.04)
        rig.capsule(f"elbow_{side}", elbow, wrist, 0.038, 0.028)
        rig.ellipsoid(f"wrist_{side}", wrist + 0.055 * d2, (0.065, 0.045, 0.018), axis=d2, up=(0, 0, 1))
    return rig


def build_human_template(*, cfg: Optional[SyntheticConfig] = None) -> Creature:
    """The one humanoid template mesh (built once; subjects deform it, never remesh it)."""
    cfg = cfg or SyntheticConfig()
    rig = _human_rig()
    n = cfg.human_vertices
    tol = cfg.human_vertex_tolerance
    return _finish(rig, "human", "human", 1.0, n, int(n * (1 - tol)), int(math.ceil(n * (1 + tol))), cfg)


def human_subject(template: Creature, subject_seed, *, name: str = "human") -> Creature:
    """A subject: the template with per-bone length and girth scaling, blended by the skinning weights.

    Bone j (joint j to its first child) gets ``A_j(x) = J'_j + s_j P_j (x - J_j) + g_j (I - P_j)(x - J_j)`` with
    ``P_j`` the projector on the bone direction; vertices move by ``sum_j w_j A_j(v)`` and child joints by their
    parent's map, so the vertex count and faces stay the template's.
    """
    rng = np.random.default_rng(subject_seed)
    u = _uniform(rng)
    height, girth, belly = u(0.9, 1.1), u(0.85, 1.3), u(0.9, 1.25)
    leg, arm, torso, head = u(0.92, 1.08), u(0.92, 1.08), u(0.93, 1.07), u(0.93, 1.07)
    names = template.joint_names
    J = len(names)
    s, g = np.ones(J), np.ones(J)
    for j, nm in enumerate(names):
        if nm.split("_")[0] in ("hip", "knee", "ankle"):
            s[j], g[j] = leg, girth ** 0.8
        elif nm.split("_")[0] in ("shoulder", "elbow", "wrist"):
            s[j], g[j] = arm, girth ** 0.7
        elif nm in ("root", "spine"):
            s[j], g[j] = torso, girth * belly
        elif nm in ("chest", "neck") or nm.startswith("collar"):
            s[j], g[j] = torso, girth
        elif nm.startswith("head"):
            s[j], g[j] = head, head
    Jt = template.joints.astype(np.float64)
    parents = template.parents
    dirs = np.zeros((J, 3))
    for j in range(J):
        kids = [k for k in range(J) if parents[k] == j]
        d = Jt[kids[0]] - Jt[j] if kids else Jt[j] - Jt[parents[j]]
        dirs[j] = _unit(d)
    P = np.einsum("ja,jb->jab", dirs, dirs)
    A = s[:, None, None] * P + g[:, None, None] * (np.eye(3)[None] - P)  # (J, 3, 3)
    Jn = np.empty_like(Jt)
    Jn[0] = Jt[0]
    for j in range(1, J):
        k = parents[j]
        Jn[j] = Jn[k] + A[k] @ (Jt[j] - Jt[k])
    v = template.vertices.astype(np.float64)
    mapped = Jn[None] + np.einsum("jab,njb->nja", A, v[:, None] - Jt[None])  # (N, J, 3)
    v = np.einsum("nj,nja->na", template.weights.astype(np.float64), mapped) * height
    Jn = Jn * height
    shift = np.array([0.0, -v[:, 1].min(), 0.0])
    return dataclasses.replace(template, name=name, scale=height, joints=(Jn + shift).astype(np.float32),
                               vertices=(v + shift).astype(np.float32))


def _arms(pose: _Pose, pitch=0.0, roll=0.0, elbow=0.0, yaw=0.0, side=None):
    for sd, sx in (("l", 1), ("r", -1)):
        if side is None or side == sd:
            pose.add(f"shoulder_{sd}", pitch=pitch, roll=sx * roll, yaw=sx * yaw)
            pose.add(f"elbow_{sd}", pitch=elbow)


def _h_jumping_jacks(pose, t, u, sf, af):
    phase = 2 * np.pi * 0.9 * sf * t + u(0, 2 * np.pi)
    c = 0.5 * (1 - np.cos(phase))
    _arms(pose, roll=2.0 * af * c)
    for sd, sx in (("l", 1), ("r", -1)):
        pose.add(f"hip_{sd}", roll=sx * 0.32 * af * c)
        pose.add(f"ankle_{sd}", roll=-sx * 0.3 * af * c)
    return 0.07 * af * np.abs(np.sin(phase)), None


def _h_punching(pose, t, u, sf, af):
    phase = 2 * np.pi * 0.9 * sf * t + u(0, 2 * np.pi)
    for sd, off in (("l", 0.0), ("r", np.pi)):
        p = np.maximum(0, np.sin(phase + off)) ** 2
        _arms(pose, side=sd, pitch=-0.7 - 0.8 * af * p, roll=-0.55, elbow=-1.9 * (1 - p) - 0.15)
    pose.add("chest", yaw=0.3 * af * np.sin(phase))
    pose.add("spine", yaw=0.1 * af * np.sin(phase))
    return np.zeros_like(t), None


def _h_running(pose, t, u, sf, af, f=1.5, hip=0.9, knee=1.5):
    phase = 2 * np.pi * f * sf * t + u(0, 2 * np.pi)
    for sd, off in (("l", 0.0), ("r", np.pi)):
        k = np.maximum(0, np.sin(phase + off))
        pose.add(f"hip_{sd}", pitch=-hip * af * k)
        pose.add(f"knee_{sd}", pitch=knee * af * k)
        pose.add(f"ankle_{sd}", pitch=0.3 * k)
        _arms(pose, side=sd, pitch=0.6 * af * np.sin(phase + off), roll=-0.45, elbow=-1.3)
    return 0.03 * np.abs(np.sin(phase)), None


def _h_knees(pose, t, u, sf, af):
    return _h_running(pose, t, u, sf, af, f=0.7, hip=1.4, knee=1.7)


def _h_chicken_wings(pose, t, u, sf, af):
    phase = 2 * np.pi * 1.4 * sf * t + u(0, 2 * np.pi)
    flap = 0.5 + 0.5 * np.sin(phase)
    _arms(pose, roll=0.1 + 0.7 * af * flap, elbow=-2.1, pitch=-0.2)
    return np.zeros_like(t), None


def _h_shake_arms(pose, t, u, sf, af):
    phase = 2 * np.pi * 3.0 * sf * t + u(0, 2 * np.pi)
    for sd, off in (("l", 0.0), ("r", 1.3)):
        _arms(pose, side=sd, pitch=-0.9 + 0.2 * af * np.sin(phase + off), roll=-0.3 + 0.25 * af * np.sin(phase + off + 1),
              elbow=-0.4 + 0.3 * np.sin(phase + off))
    pose.add("chest", roll=0.04 * np.sin(phase))
    return np.zeros_like(t), None


def _h_hips(pose, t, u, sf, af):
    phase = 2 * np.pi * 0.7 * sf * t + u(0, 2 * np.pi)
    roll, pitch = 0.12 * af * np.sin(phase), 0.1 * af * np.cos(phase)
    pose.add("root", roll=roll, pitch=pitch)
    pose.add("spine", roll=-0.7 * roll, pitch=-0.7 * pitch)
    pose.add("chest", roll=-0.3 * roll, pitch=-0.3 * pitch)
    for sd in ("l", "r"):
        pose.add(f"hip_{sd}", roll=-roll, pitch=-pitch)
    _arms(pose, roll=0.25, elbow=-0.3)
    offset = np.stack([0.05 * af * np.sin(phase), np.zeros_like(t), 0.04 * af * np.cos(phase)], axis=-1)
    return np.zeros_like(t), offset


def _h_squats(pose, t, u, sf, af):
    phase = 2 * np.pi * 0.45 * sf * t + u(0, 2 * np.pi)
    c = af * 0.5 * (1 - np.cos(phase))
    for sd in ("l", "r"):
        pose.add(f"hip_{sd}", pitch=-1.3 * c)
        pose.add(f"knee_{sd}", pitch=2.0 * c)
        pose.add(f"ankle_{sd}", pitch=-0.7 * c)
    pose.add("spine", pitch=0.45 * c)
    _arms(pose, pitch=-1.3 * c, roll=-0.4 * c)
    return np.zeros_like(t), None


def _h_one_leg_jump(pose, t, u, sf, af):
    phase = 2 * np.pi * 1.3 * sf * t + u(0, 2 * np.pi)
    up, sx = ("l", 1) if u(0, 1) < 0.5 else ("r", -1)
    pose.add(f"hip_{up}", pitch=-0.5)
    pose.add(f"knee_{up}", pitch=1.3)
    _arms(pose, roll=0.5 + 0.15 * np.sin(phase), elbow=-0.3)
    other = "r" if up == "l" else "l"
    k = np.maximum(0, -np.sin(phase))
    pose.add(f"hip_{other}", pitch=-0.25 * k)
    pose.add(f"knee_{other}", pitch=0.45 * k)
    pose.add(f"ankle_{other}", pitch=-0.2 * k)
    pose.add("root", roll=-sx * 0.05)
    return 0.08 * af * np.maximum(0, np.sin(phase)), None


def _h_walking(pose, t, u, sf, af):
    f = 0.9 * sf
    phase = 2 * np.pi * f * t + u(0, 2 * np.pi)
    A = 0.42 * af
    for sd, off in (("l", 0.0), ("r", np.pi)):
        ph = phase + off
        pose.add(f"hip_{sd}", pitch=-A * np.sin(ph))
        bend = 0.9 * np.maximum(0, np.cos(ph)) ** 1.5
        pose.add(f"knee_{sd}", pitch=bend)
        pose.add(f"ankle_{sd}", pitch=-0.3 * bend)
        _arms(pose, side=sd, pitch=-0.35 * af * np.sin(ph + np.pi), roll=-0.5, elbow=-0.25)
    pose.add("chest", yaw=0.08 * np.sin(phase))
    dist = np.cumsum(np.full_like(t, 2 * 0.9 * math.sin(A) * f)) * (t[1] - t[0] if len(t) > 1 else 0.0)
    offset = np.stack([np.zeros_like(t), np.zeros_like(t), dist], axis=-1)
    return 0.01 * np.abs(np.sin(2 * phase)), offset


def _h_light_hopping_stiff(pose, t, u, sf, af):
    phase = 2 * np.pi * 1.8 * sf * t + u(0, 2 * np.pi)
    _arms(pose, roll=-0.45, elbow=-0.1 + 0.05 * np.sin(phase))
    for sd in ("l", "r"):
        pose.add(f"ankle_{sd}", pitch=0.15 * np.maximum(0, np.sin(phase)))
    return 0.05 * af * np.maximum(0, np.sin(phase)), None


_HUMAN_MOTION_FNS: Dict[str, Callable] = {
    "jumping_jacks": _h_jumping_jacks, "punching": _h_punching, "running_on_spot": _h_running, "knees": _h_knees,
    "chicken_wings": _h_chicken_wings, "shake_arms": _h_shake_arms, "hips": _h_hips, "squats": _h_squats,
    "one_leg_jump": _h_one_leg_jump, "walking": _h_walking, "light_hopping_stiff": _h_light_hopping_stiff,
}


def animate_human(subject: Creature, motion: str, num_frames: int, motion_seed, *,
                  cfg: Optional[SyntheticConfig] = None) -> Animation:
    """Animate a humanoid subject with a D-FAUST-style motion (see HUMAN_MOTIONS)."""
    cfg = cfg or SyntheticConfig()
    if motion not in _HUMAN_MOTION_FNS:
        raise ValueError(f"motion must be one of {list(_HUMAN_MOTION_FNS)}, got {motion!r}")
    rng = np.random.default_rng(motion_seed)
    u = _uniform(rng)
    sf = u(1 - cfg.speed_jitter, 1 + cfg.speed_jitter)
    af = u(1 - cfg.amplitude_jitter, 1 + cfg.amplitude_jitter)
    dt = 1.0 / cfg.fps
    t = np.arange(num_frames) * dt
    pose = _Pose(subject, num_frames)
    # idle life on top of every motion: breathing and a little head movement
    pose.add("chest", pitch=0.015 * np.sin(2 * np.pi * 0.3 * t))
    pose.add("neck", yaw=0.06 * np.sin(2 * np.pi * u(0.1, 0.3) * t + u(0, 6)))
    lift, offset = _HUMAN_MOTION_FNS[motion](pose, t, u, sf, af)
    m = _Motion(pose.angles, np.zeros(num_frames), np.zeros(num_frames), lift, True, offset)
    return _pose_sequence(subject, m, dt)

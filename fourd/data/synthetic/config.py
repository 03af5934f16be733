"""Configuration of the synthetic generator: body plans, motion and subject names, :class:`SyntheticConfig` and
its presets."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Dict, List, Tuple

BODY_PLANS: Tuple[str, ...] = ("quadruped", "biped", "bird", "snake", "fish")
#: motion families per body plan; identities cycle through a seeded permutation of these
PLAN_MOTIONS: Dict[str, Tuple[str, ...]] = {
    "quadruped": ("walk", "trot", "gallop", "jump", "idle", "turn"),
    "biped": ("walk", "run", "jump", "wave", "idle"),
    "bird": ("flap", "glide", "hop", "peck"),
    "snake": ("slither", "coil", "rear"),
    "fish": ("swim", "turn", "dart"),
}
#: the ten D-FAUST subject ids (quickstart uses the first few)
HUMAN_SUBJECTS: Tuple[str, ...] = (
    "50002", "50004", "50007", "50009", "50020", "50021", "50022", "50025", "50026", "50027",
)
#: the humanoid motions (`fourd.data.synthetic.humans` animates each)
HUMAN_MOTIONS: Tuple[str, ...] = (
    "jumping_jacks", "punching", "running_on_spot", "squats", "hips", "knees",
    "chicken_wings", "shake_arms", "one_leg_jump", "walking", "light_hopping_stiff",
)


@dataclass
class SyntheticConfig:
    """Every size and choice of the generator. Build with :meth:`preset` or directly."""

    seed: int = 0
    #: write the animals (DeformingThings4D layout)
    animals: bool = True
    #: write the humanoids (one D-FAUST registrations hdf5)
    humans: bool = True
    #: body plans to build, dealt round-robin to the identities
    body_plans: List[str] = field(default_factory=lambda: list(BODY_PLANS))
    #: animal identities in total (identity i gets body_plans[i % len(body_plans)])
    num_identities: int = 24
    #: sequences per identity (motion families are cycled; repeats get a variant number: walk, walk2, ...)
    motions_per_identity: int = 8
    #: frames per animal sequence, drawn uniformly in [min_frames, max_frames]
    min_frames: int = 20
    max_frames: int = 40
    #: vertices per animal mesh: a target is drawn per identity and the grid refined until inside the range
    min_vertices: int = 1500
    max_vertices: int = 2500
    #: humanoid subjects (the first of HUMAN_SUBJECTS) and their motions (every subject does each)
    num_subjects: int = 6
    human_motions: List[str] = field(default_factory=lambda: list(HUMAN_MOTIONS[:5]))
    #: vertex count of the one humanoid template (met within human_vertex_tolerance)
    human_vertices: int = 2000
    human_vertex_tolerance: float = 0.1
    human_min_frames: int = 32
    human_max_frames: int = 60
    #: frames per second of the animation clock (sets speeds; not stored in the files)
    fps: float = 30.0
    #: overall creature size factor range
    min_scale: float = 0.8
    max_scale: float = 1.3
    #: per-sequence speed / amplitude factors are drawn in [1 - jitter, 1 + jitter]
    speed_jitter: float = 0.25
    amplitude_jitter: float = 0.25
    #: smooth-union radius of the implicit surface, as a fraction of the creature's scale
    blend: float = 0.035
    #: softmax temperature of the skinning weights, as a fraction of the creature's scale
    skin_falloff: float = 0.03
    #: weights below this are dropped before normalising
    min_weight: float = 1e-3
    #: no primitive is thinner than this many voxels (keeps thin parts connected at low resolution)
    min_radius_voxels: float = 0.9
    #: Taubin smoothing iterations on the extracted surface
    smoothing_iterations: int = 6
    #: grid refinement passes at most when matching the vertex range
    max_mesh_passes: int = 5
    #: also write <root>/synthetic.json (config and sequence list)
    write_manifest: bool = True

    def __post_init__(self):
        # Hydra hands over ListConfig / tuples: keep plain lists so the config stays JSON-serialisable
        self.body_plans = [str(p) for p in self.body_plans]
        self.human_motions = [str(m) for m in self.human_motions]
        unknown = [p for p in self.body_plans if p not in PLAN_MOTIONS]
        if unknown:
            raise ValueError(f"body_plans: unknown {unknown}; choose from {list(PLAN_MOTIONS)}")
        bad = [m for m in self.human_motions if m not in HUMAN_MOTIONS]
        if bad:
            raise ValueError(f"human_motions: unknown {bad}; choose from {list(HUMAN_MOTIONS)}")
        if not 1 <= self.min_frames <= self.max_frames:
            raise ValueError(f"need 1 <= min_frames <= max_frames, got {self.min_frames}, {self.max_frames}")
        if not 1 <= self.human_min_frames <= self.human_max_frames:
            raise ValueError(
                f"need 1 <= human_min_frames <= human_max_frames, got {self.human_min_frames}, {self.human_max_frames}"
            )
        if not 100 <= self.min_vertices <= self.max_vertices:
            raise ValueError(f"need 100 <= min_vertices <= max_vertices, got {self.min_vertices}, {self.max_vertices}")
        if self.num_subjects > len(HUMAN_SUBJECTS):
            raise ValueError(f"num_subjects must be <= {len(HUMAN_SUBJECTS)}, got {self.num_subjects}")
        if self.num_identities < 0 or self.motions_per_identity < 0 or self.num_subjects < 0:
            raise ValueError("num_identities, motions_per_identity and num_subjects must be >= 0")

    @classmethod
    def preset(cls, name: str, **overrides) -> "SyntheticConfig":
        """A named preset ("tiny", "quickstart", "dt4d") with field ``overrides``."""
        presets = {
            "tiny": dict(
                num_identities=5, motions_per_identity=2, min_frames=8, max_frames=12,
                min_vertices=500, max_vertices=1000, num_subjects=2,
                human_motions=["jumping_jacks", "squats"], human_vertices=800,
                human_min_frames=17, human_max_frames=20,
            ),
            "quickstart": dict(),
            "dt4d": dict(
                num_identities=60, motions_per_identity=30, min_frames=20, max_frames=80,
                min_vertices=5000, max_vertices=10000, num_subjects=10,
                human_motions=list(HUMAN_MOTIONS[:8]), human_vertices=6890,
                human_min_frames=40, human_max_frames=100,
            ),
        }
        if name not in presets:
            raise ValueError(f"unknown preset {name!r}; choose from {sorted(presets)}")
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(overrides) - fields)
        if unknown:
            raise ValueError(f"unknown SyntheticConfig field(s) {unknown}")
        return cls(**{**presets[name], **overrides})

"""Writing the dataset: identities and motion lists per seed, the rig sidecars and :func:`generate_dataset`."""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np

from fourd.data.synthetic.config import BODY_PLANS, HUMAN_MOTIONS, HUMAN_SUBJECTS, PLAN_MOTIONS, SyntheticConfig
from fourd.data.synthetic.creatures import build_creature
from fourd.data.synthetic.humans import animate_human, build_human_template, human_subject
from fourd.data.synthetic.motions import animate
from fourd.data.synthetic.posing import Animation
from fourd.data.synthetic.rig import Creature

# ------------------------------------------------------------------------------------------------- dataset
def _plan_id(plan: str) -> int:
    return BODY_PLANS.index(plan)


def _identity_list(cfg: SyntheticConfig) -> List[Tuple[str, int, str]]:
    """(plan, index within plan, name) per identity, e.g. ('quadruped', 7, 'quadruped007')."""
    counts: Dict[str, int] = {}
    out = []
    for i in range(cfg.num_identities):
        plan = cfg.body_plans[i % len(cfg.body_plans)]
        k = counts.get(plan, 0)
        counts[plan] = k + 1
        out.append((plan, k, f"{plan}{k:03d}"))
    return out


def _motion_list(cfg: SyntheticConfig, plan: str, k: int) -> List[str]:
    fams = PLAN_MOTIONS[plan]
    order = np.random.default_rng([cfg.seed, 2, _plan_id(plan), k]).permutation(len(fams))
    out = []
    for slot in range(cfg.motions_per_identity):
        fam, variant = fams[order[slot % len(fams)]], slot // len(fams)
        out.append(fam if variant == 0 else f"{fam}{variant + 1}")
    return out


def _write_rig(path: Path, creature: Creature, anim: Animation) -> None:
    from fourd.data.formats import atomic_path

    with atomic_path(path, suffix=".npz") as tmp, open(tmp, "wb") as fh:
        np.savez(
            fh, rest_vertices=creature.vertices.astype(np.float32),
            joints=creature.joints.astype(np.float32), parents=creature.parents.astype(np.int64),
            weights=creature.weights.astype(np.float32), joint_rotations=anim.joint_rotations,
            root_translation=anim.root_translation, part_transforms=anim.part_transforms,
            joint_names=np.asarray(creature.joint_names, dtype="U32"),
        )


def generate_dataset(root, config: Optional[SyntheticConfig] = None) -> dict:
    """Write the synthetic dataset under ``root``; files already present are kept. Returns a summary dict.

    Summary keys: ``animal_sequences`` (written), ``animal_skipped``, ``identities``, ``body_plans``
    (plan -> sequences), ``human_sequences``, ``humans_skipped``, ``seconds``, ``root``.
    """
    from fourd.data.formats import MeshSequence, write_anime, write_dfaust

    cfg = config or SyntheticConfig()
    root = Path(root)
    t0 = time.perf_counter()
    summary = {"root": str(root), "animal_sequences": 0, "animal_skipped": 0, "identities": 0,
               "body_plans": {}, "human_sequences": 0, "humans_skipped": 0}
    manifest = {"config": dataclasses.asdict(cfg), "animals": [], "humans": []}
    if cfg.animals:
        for plan, k, ident in _identity_list(cfg):
            motions = _motion_list(cfg, plan, k)
            todo = []
            for slot, motion in enumerate(motions):
                seq = f"{ident}_{motion}"
                folder = root / "animals" / seq
                manifest["animals"].append({"sequence": seq, "identity": ident, "plan": plan, "motion": motion})
                if (folder / f"{seq}.anime").exists() and (folder / f"{seq}.rig.npz").exists():
                    summary["animal_skipped"] += 1
                else:
                    todo.append((slot, motion, seq, folder))
            summary["identities"] += 1
            if not todo:
                continue
            creature = build_creature(plan, [cfg.seed, 0, _plan_id(plan), k], cfg=cfg, name=ident)
            for slot, motion, seq, folder in todo:
                mrng = np.random.default_rng([cfg.seed, 1, _plan_id(plan), k, slot])
                frames = int(mrng.integers(cfg.min_frames, cfg.max_frames + 1))
                anim = animate(creature, motion, frames, mrng.integers(2**63), cfg=cfg)
                folder.mkdir(parents=True, exist_ok=True)
                write_anime(folder / f"{seq}.anime", MeshSequence(anim.vertices, creature.faces))
                _write_rig(folder / f"{seq}.rig.npz", creature, anim)
                summary["animal_sequences"] += 1
                summary["body_plans"][plan] = summary["body_plans"].get(plan, 0) + 1
    if cfg.humans and cfg.num_subjects > 0 and cfg.human_motions:
        path = root / "humans" / "registrations.hdf5"
        keys = [f"{s}_{m}" for s in HUMAN_SUBJECTS[: cfg.num_subjects] for m in cfg.human_motions]
        manifest["humans"] = keys
        if path.exists():
            summary["humans_skipped"] = len(keys)
        else:
            template = build_human_template(cfg=cfg)
            seqs = {}
            for si, subject in enumerate(HUMAN_SUBJECTS[: cfg.num_subjects]):
                body = human_subject(template, [cfg.seed, 3, si], name=subject)
                for motion in cfg.human_motions:
                    mi = HUMAN_MOTIONS.index(motion)
                    mrng = np.random.default_rng([cfg.seed, 4, si, mi])
                    frames = int(mrng.integers(cfg.human_min_frames, cfg.human_max_frames + 1))
                    anim = animate_human(body, motion, frames, mrng.integers(2**63), cfg=cfg)
                    seqs[f"{subject}_{motion}"] = MeshSequence(anim.vertices, template.faces)
            write_dfaust(path, seqs)
            summary["human_sequences"] = len(seqs)
    if cfg.write_manifest:
        from fourd.data.formats import atomic_path

        root.mkdir(parents=True, exist_ok=True)
        old = root / "synthetic.json"
        if old.exists():  # keep the other part's list when this run writes only animals or only humans
            try:
                previous = json.loads(old.read_text())
            except (OSError, ValueError):
                previous = {}
            for part, on in (("animals", cfg.animals), ("humans", cfg.humans)):
                if not on and part in previous:
                    manifest[part] = previous[part]
        with atomic_path(root / "synthetic.json") as tmp:
            tmp.write_text(json.dumps(manifest, indent=1, sort_keys=True))
    summary["seconds"] = round(time.perf_counter() - t0, 2)
    return summary

"""Procedural 4D dataset: rigged, animated creatures and humanoids, written in the real dataset formats.

The embedded default dataset of fourd. Every animal identity is a body plan (quadruped, biped, bird, snake,
fish) with random proportions; its watertight surface is the zero level set of a smooth union of tapered
capsules and ellipsoids, extracted once with marching cubes (largest component kept, light Taubin
smoothing). A skeleton (a tree of joints, parents before children) carries the shape: every primitive
belongs to one joint, and the skinning weights come from a softmax over the distances of a vertex to the
primitives of each joint. Motions are joint rotations per frame plus a root path, posed by forward
kinematics and skinned with linear blend skinning, so every frame shares one face list.

Layout written by :func:`generate_dataset` (the DeformingThings4D and D-FAUST layouts)::

    <root>/animals/<identity>_<motion>/<identity>_<motion>.anime      (fourd.data.formats.write_anime)
    <root>/animals/<identity>_<motion>/<identity>_<motion>.rig.npz    ground-truth rig, see below
    <root>/humans/registrations.hdf5                                   (fourd.data.formats.write_dfaust)
    <root>/synthetic.json                                              config + list of sequences

The ``.rig.npz`` sidecar holds ``rest_vertices`` (N, 3) float32 (the unposed mesh, same faces), ``joints`` (J, 3)
float32 rest positions, ``joint_names`` (J,) unicode, ``parents`` (J,) int64 (-1 for the
root), ``weights`` (N, J) float32 (rows sum to 1), ``joint_rotations`` (T, J, 4) float32 local rotations as
quaternions (w, x, y, z) relative to the parent (the root's includes the heading), ``root_translation`` (T, 3)
float32 (root position minus its rest position), and ``part_transforms`` (T, J, 7) float32 global
``[tx, ty, tz, qw, qx, qy, qz]`` with frame ``t`` vertex ``v_t = sum_j w_j (R(q_tj)(rest - joints_j) + t_tj)``:
the paper's Eq. 3 with part centres ``c_j = joints_j``.

Conventions: +y up, creatures face +z at frame 0 and stand on y = 0 (the lowest vertex of the rest pose).
Units are metres; creatures are roughly 0.5 - 2.5 m long. Everything is a pure function of the config's seed:
one ``numpy.random.Generator`` per (identity) and per (identity, motion), so a subset of a bigger dataset is
byte-identical to the smaller one.

Command line::

    python -m fourd.data.synthetic --out data/synthetic --preset quickstart [--seed 0] [--no-humans]
        [--no-animals] [--set key=value ...]

Modules: :mod:`~fourd.data.synthetic.config` (names, :class:`SyntheticConfig`, presets),
:mod:`~fourd.data.synthetic.kinematics` (quaternions, forward kinematics, skinning),
:mod:`~fourd.data.synthetic.rig` (skeleton + implicit surface, meshing, skinning weights, :class:`Creature`),
:mod:`~fourd.data.synthetic.creatures` (body plans), :mod:`~fourd.data.synthetic.posing` (posed sequences),
:mod:`~fourd.data.synthetic.motions` (animal motions), :mod:`~fourd.data.synthetic.humans` (humanoids),
:mod:`~fourd.data.synthetic.generate` (writing the dataset), :mod:`~fourd.data.synthetic.cli` (command line).
"""

from __future__ import annotations

import logging

from fourd.data.synthetic.config import BODY_PLANS, HUMAN_MOTIONS, HUMAN_SUBJECTS, PLAN_MOTIONS, SyntheticConfig
from fourd.data.synthetic.kinematics import _matrix_to_quat, _quat_to_matrix, forward_kinematics, skin_vertices
from fourd.data.synthetic.rig import Creature
from fourd.data.synthetic.creatures import build_creature
from fourd.data.synthetic.posing import Animation
from fourd.data.synthetic.motions import animate
from fourd.data.synthetic.humans import animate_human, build_human_template, human_subject
from fourd.data.synthetic.generate import generate_dataset
from fourd.data.synthetic.cli import main

__all__ = [
    "BODY_PLANS",
    "PLAN_MOTIONS",
    "HUMAN_SUBJECTS",
    "HUMAN_MOTIONS",
    "SyntheticConfig",
    "Creature",
    "Animation",
    "build_creature",
    "build_human_template",
    "human_subject",
    "animate",
    "animate_human",
    "forward_kinematics",
    "skin_vertices",
    "generate_dataset",
    "main",
]

log = logging.getLogger(__name__)

# 4D point-cloud-sequence completion (paper Sec. 4.5, Table 2; fourd's own SDF + skinning pipeline, not CaDeX:
# docs/fidelity.md) with checkpoints trained with task=completion:
#   python evaluate.py command=completion command.sdf=<run> command.deformation=<run> dataset=synthetic_humans
# Writes items.jsonl (per item, as they finish), metrics.json, table2.md, previews/ and tensorboard/ to command.out.
name: completion
sdf: ???              # stage-1 SDF run folder or .ckpt (trained with task=completion)
deformation: ???      # stage-1 deformation run folder or .ckpt (trained with task=completion)
split: test
resolution: 128       # marching-cubes samples per axis of the one frame-0 extraction
method: hierarchical  # mesh extraction: hierarchical | dense
precision: fp32       # field evaluation: fp32 | bf16 (| fp16 on CUDA)
batch_points: 65536
# where the motion encoder's part centres come from: mesh (the extracted frame-0 mesh, as the clean frame-0
# vertices in training) | input (the skinning predictor on the frame-0 input points)
motion_centers: mesh
num_surface_points: 100000   # surface samples per mesh per frame for Chamfer-L1
max_items: null       # null: the whole split
empty_surface: record # an item whose SDF has no surface: record (row with an error, out of the means) | raise
previews: 2           # PNG previews (input points / completed / ground truth) of the first items
preview_frames: 6
method_name: Ours (fourd)
out: null             # output folder; null: the run folder. A folder of an earlier run resumes it (see resume)
resume: true          # skip items already in out/items.jsonl (same settings required); false recomputes every item

# Encode dataset splits with frozen stage-1 checkpoints into latents z = [s | m] (what stage 2 trains on).
name: encode
sdf: ???              # stage-1 SDF run folder or .ckpt
deformation: ???      # stage-1 deformation run folder or .ckpt
splits: [train, val, test]
batch_size: 8
out: null             # null: <run folder>/latents.npz
# decode this many encoded items back to meshes (frame-0 extraction + skinning) as a round-trip check
decode_items: 2
resolution: 128

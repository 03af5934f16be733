"""Timings of the synthetic dataset generator (prints; asserts nothing).

    python benchmarks/bench_synthetic.py [--preset quickstart] [--full]

Per body plan: building one identity (implicit surface + marching cubes + weights) and posing one
sequence of max_frames frames; the humanoid template and one subject sequence; with ``--full`` the whole
preset written into a temporary folder.
"""

import argparse
import tempfile
import time

from fourd.data import synthetic as syn


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="quickstart")
    ap.add_argument("--full", action="store_true", help="also generate the whole preset once")
    args = ap.parse_args()
    cfg = syn.SyntheticConfig.preset(args.preset)
    print(f"preset {args.preset}: vertices [{cfg.min_vertices}, {cfg.max_vertices}], frames {cfg.max_frames}")
    for plan in syn.BODY_PLANS:
        t0 = time.perf_counter()
        c = syn.build_creature(plan, [cfg.seed, 0, syn.BODY_PLANS.index(plan), 0], cfg=cfg)
        t1 = time.perf_counter()
        syn.animate(c, syn.PLAN_MOTIONS[plan][0], cfg.max_frames, 0, cfg=cfg)
        t2 = time.perf_counter()
        print(f"{plan:10s} N={len(c.vertices):6d} J={len(c.joints):3d}  build {t1 - t0:6.2f} s  "
              f"pose {cfg.max_frames} frames {t2 - t1:6.3f} s")
    t0 = time.perf_counter()
    tmpl = syn.build_human_template(cfg=cfg)
    t1 = time.perf_counter()
    subject = syn.human_subject(tmpl, [cfg.seed, 3, 0])
    syn.animate_human(subject, cfg.human_motions[0], cfg.human_max_frames, 0, cfg=cfg)
    t2 = time.perf_counter()
    print(f"{'human':10s} N={len(tmpl.vertices):6d} J={len(tmpl.joints):3d}  template {t1 - t0:6.2f} s  "
          f"subject + {cfg.human_max_frames} frames {t2 - t1:6.3f} s")
    if args.full:
        with tempfile.TemporaryDirectory() as tmp:
            summary = syn.generate_dataset(tmp, cfg)
        print(f"full preset: {summary['animal_sequences']} animal + {summary['human_sequences']} human sequences "
              f"in {summary['seconds']:.1f} s")


if __name__ == "__main__":
    main()

"""Timings of the synthetic dataset generator (prints; asserts nothing).

    python benchmarks/bench_synthetic.py [--preset quickstart] [--full]

Per body plan: building one identity (implicit surface + marching cubes + weights) and posing one
sequence of max_frames frames; the humanoid template and one subject sequence; with ``--full`` the whole
preset written into a temporary folder.
"""

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import figure, machine  # noqa: E402  (benchmarks/ is the script folder)

from fourd.data import synthetic as syn  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="quickstart")
    ap.add_argument("--full", action="store_true", help="also generate the whole preset once")
    args = ap.parse_args()
    cfg = syn.SyntheticConfig.preset(args.preset)
    print(f"machine: {machine()}; preset {args.preset}: vertices [{cfg.min_vertices}, {cfg.max_vertices}], "
          f"frames {cfg.max_frames}", flush=True)
    for plan in syn.BODY_PLANS:
        t0 = time.perf_counter()
        c = syn.build_creature(plan, [cfg.seed, 0, syn.BODY_PLANS.index(plan), 0], cfg=cfg)
        t1 = time.perf_counter()
        syn.animate(c, syn.PLAN_MOTIONS[plan][0], cfg.max_frames, 0, cfg=cfg)
        t2 = time.perf_counter()
        what = f"{plan}, N={len(c.vertices)}, J={len(c.joints)}, preset {args.preset}"
        figure(f"build one identity ({what})", t1 - t0, "s")
        figure(f"pose {cfg.max_frames} frames ({what})", t2 - t1, "s")
    t0 = time.perf_counter()
    tmpl = syn.build_human_template(cfg=cfg)
    t1 = time.perf_counter()
    subject = syn.human_subject(tmpl, [cfg.seed, 3, 0])
    syn.animate_human(subject, cfg.human_motions[0], cfg.human_max_frames, 0, cfg=cfg)
    t2 = time.perf_counter()
    what = f"human, N={len(tmpl.vertices)}, J={len(tmpl.joints)}, preset {args.preset}"
    figure(f"human template ({what})", t1 - t0, "s")
    figure(f"human subject + {cfg.human_max_frames} frames ({what})", t2 - t1, "s")
    if args.full:
        with tempfile.TemporaryDirectory() as tmp:
            summary = syn.generate_dataset(tmp, cfg)
        figure(f"full preset {args.preset}", summary["seconds"], "s",
               f"{summary['animal_sequences']} animal + {summary['human_sequences']} human sequences")


if __name__ == "__main__":
    main()

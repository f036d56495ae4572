"""Calibration of the synthetic MDE prior: AbsRel and δ1 after per-image affine alignment.

    python bench/mde_prior.py                          # procedural, synthetic, redwood, hypersim
    python bench/mde_prior.py --frames 8 --terms       # fewer rooms, and each error term alone

The protocol is the zero-shot relative-depth one of Depth Anything V1/V2 (docs/MDE.md §3,
`dtofsim.mde.calibration.aligned_errors`): least-squares scale and shift of the prior's inverse
depth against the GT's, per image, then AbsRel and δ1 in depth, averaged over images. The
papers' NYUv2 figures are printed beside ours; that is the target (AbsRel 0.043–0.053, δ1
0.973–0.981).

Sources (frames of more than one kind, none of them tuned on):
- procedural: Mitsuba rooms (`--source procedural`, root seed `--seed`, `--resolution`, 8 spp);
  they hold many more mirror and glass pixels than NYUv2, so the table also gives the pixels
  outside mirrors and glass and the frames that have none;
- synthetic: the numpy box rooms (`--source synthetic`);
- redwood-sample, hypersim-sample: the real frames of ../shared/data through datasets.toml
  (skipped with a note where that folder is absent); Redwood's Kinect depth has holes (scored
  on the valid pixels), Hypersim's sample has no RGB, so its texture term is 0.

Each frame's prior is drawn with default_rng(SeedSequence([prior seed, frame index])).
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np

from dtofsim.materials import MATERIALS
from dtofsim.mde.calibration import PAPER_NYU, aligned_errors
from dtofsim.mde.synthetic import SyntheticMDE

REFLECTIVE = (MATERIALS["mirror"], MATERIALS["transparent"])
TERMS = ("warp", "drift", "edge_shift_frac", "blur_frac", "texture", "noise", "mirror_read", "glass_read")


def frames_of(source: str, n: int, seed: int, resolution: tuple[int, int]) -> list[Any]:
    from dtofsim.sources import open_source

    if source in ("procedural", "synthetic"):
        src = open_source(source, root_seed=seed, resolution=resolution, spp=8 if source == "procedural" else None)
        return [src.frame(i)[0] for i in range(n)]
    from dtofsim import datasets

    ds = datasets.open(source)
    return [ds[i] for i in range(min(n, len(ds)))]


def score(prior: SyntheticMDE, frames: list[Any], seed: int) -> dict[str, float]:
    """Mean AbsRel / δ1 over the frames: all pixels, outside mirrors and glass, frames without them."""
    rows: dict[str, list[dict[str, float]]] = {"all": [], "non-reflective pixels": [], "frames without mirror/glass": []}
    t = time.perf_counter()
    for i, fr in enumerate(frames):
        inv, _ = prior.predict(fr, np.random.default_rng(np.random.SeedSequence([seed, i])))
        rows["all"].append(aligned_errors(inv, fr.depth))
        mat = getattr(fr, "material", None)
        refl = np.isin(mat, REFLECTIVE) if mat is not None else np.zeros(fr.depth.shape, bool)
        if refl.any() and not refl.all():
            rows["non-reflective pixels"].append(aligned_errors(inv, fr.depth, score_mask=~refl))
        else:
            rows["non-reflective pixels"].append(rows["all"][-1])
            rows["frames without mirror/glass"].append(rows["all"][-1])
    out = {"ms": 1e3 * (time.perf_counter() - t) / max(len(frames), 1)}
    for k, r in rows.items():
        out[k + " absrel"] = float(np.mean([x["absrel"] for x in r])) if r else float("nan")
        out[k + " d1"] = float(np.mean([x["d1"] for x in r])) if r else float("nan")
        out[k + " n"] = len(r)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=24, help="procedural / synthetic frames per source")
    ap.add_argument("--seed", type=int, default=7000, help="root seed of the rendered rooms (not a test set's)")
    ap.add_argument("--prior-seed", type=int, default=5)
    ap.add_argument("--resolution", default="256x192", help="W×H of the procedural and synthetic frames")
    ap.add_argument("--sources", default="procedural,synthetic,redwood-sample,hypersim-sample")
    ap.add_argument("--terms", action="store_true", help="also score each error term alone (others off)")
    args = ap.parse_args()
    w, h = (int(v) for v in args.resolution.lower().split("x"))
    prior = SyntheticMDE()
    print(f"synthetic prior {prior!r}")
    print("\npapers, zero-shot relative depth on NYUv2 (AbsRel / δ1):")
    for name, (a, d) in PAPER_NYU.items():
        print(f"  {name:26s} {a:.3f} / {d:.3f}")
    sets: dict[str, list[Any]] = {}
    for source in args.sources.split(","):
        try:
            sets[source] = frames_of(source, args.frames, args.seed, (w, h))
        except (FileNotFoundError, OSError, ValueError, KeyError) as exc:
            print(f"\n{source}: skipped ({exc})")
    print(f"\nsynthetic prior after per-image affine alignment in inverse depth (AbsRel / δ1; {args.resolution} "
          "for procedural and synthetic, native size for datasets):")
    head = f"  {'source':16s} {'frames':>6s}  {'all pixels':>15s}  {'non-reflective px':>17s}  {'frames w/o mirror/glass':>25s}  ms/frame"
    print(head)
    for source, frames in sets.items():
        r = score(prior, frames, args.prior_seed)
        print(f"  {source:16s} {len(frames):6d}  {r['all absrel']:.4f} / {r['all d1']:.4f}  "
              f"{r['non-reflective pixels absrel']:8.4f} / {r['non-reflective pixels d1']:.4f}  "
              f"{r['frames without mirror/glass absrel']:9.4f} / {r['frames without mirror/glass d1']:.4f} "
              f"({r['frames without mirror/glass n']:2d})  {r['ms']:6.0f}")
    if args.terms:
        print("\neach term alone (the others at 0), AbsRel / δ1 over all pixels:")
        zero = {t: 0.0 for t in TERMS}
        print(f"  {'term':16s}" + "".join(f"{s:>22s}" for s in sets))
        for term in TERMS:
            one = SyntheticMDE(**{**zero, term: prior.config()[term]})
            cells = []
            for frames in sets.values():
                r = score(one, frames, args.prior_seed)
                cells.append(f"{r['all absrel']:.4f} / {r['all d1']:.4f}")
            print(f"  {term:16s}" + "".join(f"{c:>22s}" for c in cells))


if __name__ == "__main__":
    main()

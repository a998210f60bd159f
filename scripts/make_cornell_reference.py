"""Build tests/fixtures/cornell_reference.npz: a converged Cycles Diffuse bake of the bundled
Cornell box on the UVs of a default bake (not a test; about 20 minutes on 2 cores).

    python scripts/make_cornell_reference.py [--spp 8192] [--from REFERENCE.npz BAKE_DIR]

The acceptance test (tests/test_cornell_reference.py) compares baker's default bake with it.
A 512-spp reference, what `baker validate` computes by default, measures a 2.5 % RMSE as
2.7-3.5 % (Cycles' heavy-tailed noise is not removed well enough by the 4-seed correction);
an 8192-spp one gives 2.46-2.49 % from any two of its four seeds.

Stored: ``lum`` (K, H, W) float32 luminance of each seed's bake (row 0 = top), ``uvs`` the
lightmap UVs it was baked on, ``blend_sha256`` of blend_files/cornell_box.blend, ``spp_per_seed``
and ``bounces``. ``--from`` converts a reference a validation already computed (its
``reference.npz`` and the bake folder it belongs to) instead of running Cycles.
"""

from __future__ import annotations

import argparse
import hashlib
import tempfile
from pathlib import Path

import numpy as np

from baker.color import LUMA

REPO = Path(__file__).resolve().parents[1]
BLEND = REPO / "blend_files" / "cornell_box.blend"
OUT = REPO / "tests" / "fixtures" / "cornell_reference.npz"


def blend_sha256() -> str:
    return hashlib.sha256(BLEND.read_bytes()).hexdigest()


def main() -> None:
    import baker
    from baker import validate as V

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spp", type=int, default=8192, help="Cycles samples per texel, over 4 seeds")
    ap.add_argument("--from", dest="src", nargs=2, metavar=("REFERENCE", "BAKE_DIR"))
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        if args.src:
            ref = V.Reference.load(Path(args.src[0]))
            bake = V.load_bake(args.src[1])
        else:
            baker.bake(BLEND, out=Path(tmp) / "bake")
            bake = V.load_bake(Path(tmp) / "bake")
            ref = V.compute_reference(bake, spp=args.spp, cameras=False)
        fresh = baker.bake(BLEND, write=False, samples=1)  # the UVs a default bake gets now
        if not np.array_equal(fresh.atlas.uvs, bake.atlas.uvs):
            raise SystemExit("the reference's UVs are not those of a default bake")
        lum = (ref.texel_seeds[0].astype(np.float64) @ LUMA).astype(np.float32)
        np.savez_compressed(OUT, lum=lum, uvs=bake.atlas.uvs, blend_sha256=np.array(blend_sha256()),
                            spp_per_seed=np.array(int(ref.key["spp_per_seed"])),
                            bounces=np.array(int(ref.key["bounces"])))
    print(f"wrote {OUT} ({OUT.stat().st_size / 1e6:.1f} MB): {lum.shape[0]} seeds x "
          f"{int(ref.key['spp_per_seed'])} spp")


if __name__ == "__main__":
    main()

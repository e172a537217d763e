"""`ribpath compound` on the shared real PLUS recording against PLUS's own reconstruction of it:
normalised cross-correlation on their overlap, the share of PLUS's voxels covered, seconds.

python benchmarks/bench_compound_plus.py [--data ../shared/data/real/us]
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import SimpleITK as sitk

from ribpath.plus import read_recording
from ribpath_compound.plus_volume import compare, compound_recording, write_volume


def main() -> None:
    here = Path(__file__).resolve().parents[1]
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=here.parent / "shared" / "data" / "real" / "us")
    args = ap.parse_args()
    recording = args.data / "SpinePhantomFreehand.igs.mha"
    config = args.data / "PlusDeviceSet_SpinePhantomFreehandReconstructionOnly.xml"
    reference = sitk.ReadImage(str(args.data / "SpinePhantomFreehandReconstructed.mha"))
    t = time.perf_counter()
    volume, info = compound_recording(recording, config)
    seconds = time.perf_counter() - t
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "volume.mha"
        write_volume(volume, out)
        score = compare(sitk.ReadImage(str(out)), reference)
    shear = read_recording(recording, config).to_sweep().meta["ribpath_ShearErrorMm"]
    print(f"calibration shear left by the rigid pose the chain uses: {shear} mm at most")
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
        f"{info['frames']} frames, settings {info['settings']}"
    )
    print(
        "| volume (x y z) | PLUS's (x y z) | NCC on the overlap | PLUS voxels covered | seconds |"
    )
    print("|---|---|---|---|---|")
    print(
        f"| {' x '.join(map(str, info['shape_zyx'][::-1]))} | "
        f"{' x '.join(map(str, reference.GetSize()))} | {score['ncc']:.3f} | "
        f"{score['coverage']:.1%} | {seconds:.1f} |"
    )


if __name__ == "__main__":
    main()

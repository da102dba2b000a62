"""Packs the wheels a device call needs into as few calls as the tree limit allows.

The device machine lacks mujoco, mujoco-mjx, warp-lang, brax (``envs`` builds on its ``Env``),
jaxopt (which brax imports), trimesh (MJX's meshes) and gymnasium-robotics (for the assets):
``WARP_STAGES_NEED``; a training stage's evaluation in gymnasium-robotics' own env also needs
gymnasium, glfw and pettingzoo, ``GYMNASIUM_EVAL_NEEDS``. Both are checked before packing.
Together their wheels are ~190 MB, three calls' worth of the 64 MiB a call carries. Most of
that is deflate-compressed shared objects (warp.so alone is 278 MiB unpacked) and assets no
jaxher env reads (gymnasium-robotics' Adroit and Kitchen models). This script rewrites each
wheel with the members it lists in ``DROP`` left out (and their RECORD rows), LZMA-compressed
(a zip method pip reads), bundles the wheels in one tar and splits that with
``benchmarks/split_wheel.sh`` into ``.wq/1``, ``.wq/2``, ...: two calls for the Warp stages'
wheels instead of four. The campaign's ``parts`` stage joins the parts on the warm machine,
checks the SHA-256 and unpacks the wheels into ``runs/wq``, from where every later stage of
that machine installs them with no ``carry`` at all::

    python3 benchmarks/pack_wheels.py WHEEL... [--part-mb 60]
    run(command="bash benchmarks/campaign.sh parts && bash benchmarks/campaign.sh samplers $OUT",
        carry=[".wq/1"])  # samplers: pure JAX, no wheels; the call measures something too
    run(command="bash benchmarks/campaign.sh parts && bash benchmarks/campaign.sh envs-warp $OUT",
        carry=[".wq/2"])

Members kept are byte-identical to the original wheel's; only their compression changes.
"""

from __future__ import annotations

import argparse
import csv
import fnmatch
import hashlib
import io
import os
import re
import subprocess
import sys
import tarfile
import tempfile
import zipfile
from pathlib import Path

# Distributions the Warp stages (envs.py --impl warp, warp_physics.py) import that the GPU
# image lacks (its list: benchmarks/gpu_image_packages.txt). A test imports those stages with
# every distribution outside the two refused, so a name missing here fails it.
WARP_STAGES_NEED = (
    "brax",
    "gymnasium_robotics",
    "jaxopt",
    "mujoco",
    "mujoco_mjx",
    "trimesh",
    "warp_lang",
)

# What the training stages' GYM_EVAL (train.py --gymnasium-eval: envs.reference) imports
# beyond those: gymnasium, glfw (gymnasium's MuJoCo renderer, imported with the env even when
# nothing is drawn), and pettingzoo, which gymnasium-robotics imports at its own import (its
# multi-agent envs). The 2026-12-21 bundle lacked them, and two Hand runs on Warp failed
# at their evaluation, after the training; a test builds the reference env with only the GPU
# image and both tuples importable.
GYMNASIUM_EVAL_NEEDS = (
    "farama_notifications",
    "glfw",
    "gymnasium",
    "pettingzoo",
)

# Members no device stage imports or reads: Warp's examples and tests, and the
# gymnasium-robotics assets of tasks jaxher does not port (Fetch and Hand assets are kept).
DROP = (
    "warp/examples/*",
    "warp/tests/*",
    "gymnasium_robotics/envs/assets/adroit_hand/*",
    "gymnasium_robotics/envs/assets/kitchen_franka/*",
)


def slim_wheel(src: Path, dst: Path, drop: tuple[str, ...] = DROP) -> tuple[int, int]:
    """Writes ``src`` without its members matching ``drop`` to ``dst``, LZMA-compressed.

    Returns:
      (members kept, members dropped).
    """
    kept = dropped = 0
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_LZMA) as zout:
        gone = {n for n in zin.namelist() if any(fnmatch.fnmatch(n, p) for p in drop)}
        for info in zin.infolist():
            if info.filename in gone:
                dropped += 1
                continue
            data = zin.read(info)
            if info.filename.endswith(".dist-info/RECORD"):
                data = _record_without(data, gone)
            out = zipfile.ZipInfo(info.filename, info.date_time)
            out.external_attr = info.external_attr  # keeps the executable bits of .so files
            out.compress_type = zipfile.ZIP_LZMA
            zout.writestr(out, data)
            kept += 1
    return kept, dropped


def _record_without(record: bytes, gone: set[str]) -> bytes:
    rows = [r for r in csv.reader(io.StringIO(record.decode())) if r and r[0] not in gone]
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(rows)
    return buf.getvalue().encode()


def pack(wheels: list[Path], work: Path, drop: tuple[str, ...] = DROP) -> Path:
    """Slims every wheel into ``work`` and tars them; returns the tar (named by its hash)."""
    work.mkdir(parents=True, exist_ok=True)
    slim = []
    for src in wheels:
        dst = work / src.name
        kept, dropped = slim_wheel(src, dst, drop)
        mib = src.stat().st_size / 2**20, dst.stat().st_size / 2**20
        print(
            f"{src.name}: {kept} members kept, {dropped} dropped, {mib[0]:.1f} -> {mib[1]:.1f} MiB"
        )
        slim.append(dst)
    tmp = work / "bundle.tar"
    with tarfile.open(tmp, "w", format=tarfile.PAX_FORMAT) as tar:
        for path in slim:
            tar.add(path, arcname=path.name)
    digest = hashlib.sha256(tmp.read_bytes()).hexdigest()[:12]
    bundle = work / f"wheels-{digest}.tar"
    os.replace(tmp, bundle)
    for path in slim:
        path.unlink()
    return bundle


def normalise(name: str) -> str:
    """A distribution's name as ``WARP_STAGES_NEED`` spells it (PEP 503 runs, as ``_``)."""
    return re.sub(r"[-_.]+", "_", name).lower()


def _distribution(wheel: Path) -> str:
    return normalise(wheel.name.split("-")[0])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("wheels", nargs="+", type=Path, metavar="WHEEL")
    parser.add_argument("--part-mb", type=int, default=60, help="MiB a part (1 to 60)")
    parser.add_argument(
        "--partial",
        action="store_true",
        help="pack without some of WARP_STAGES_NEED (the Warp stages then fail to import)",
    )
    args = parser.parse_args(argv)
    bad = [str(w) for w in args.wheels if w.suffix != ".whl" or not w.is_file()]
    if bad:
        parser.error(f"not wheel files: {', '.join(bad)}")
    names = [_distribution(w) for w in args.wheels]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:  # pip refuses two versions of one distribution in one install
        parser.error(f"more than one wheel of {', '.join(twice)}")
    missing = [n for n in WARP_STAGES_NEED + GYMNASIUM_EVAL_NEEDS if n not in names]
    if missing and not args.partial:
        parser.error(
            f"the Warp stages (and their GYM_EVAL) also import {', '.join(missing)}, which the "
            "GPU image lacks: add their wheels (benchmarks/README.md downloads them into .whl/) "
            "or pass --partial"
        )
    if not 1 <= args.part_mb <= 60:
        parser.error(
            f"--part-mb must be from 1 to 60 (a call carries 64 MiB in all), got {args.part_mb}"
        )
    with tempfile.TemporaryDirectory() as work:
        bundle = pack([w.resolve() for w in args.wheels], Path(work))
        split = Path(__file__).resolve().parent / "split_wheel.sh"
        return subprocess.run(["bash", str(split), str(bundle), str(args.part_mb)]).returncode


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Build the Blender extension zip: stage ``blender_addon/`` with the wheels it needs, then validate and
build it with Blender's own extension tool (``blender_ext.py``, shipped in the bpy wheel).

The extension does not copy the package's code: it bundles ``multilog_bpy`` as a wheel (built from this
checkout) plus the libraries Blender does not ship (opencv-python-headless, scipy, tqdm; Blender has
numpy), at the versions installed here, for one platform (default: this machine's).

    python scripts/build_addon.py [--out build/addon] [--platform linux-x64]

Prints the zip's path. Exit 2 with one line on failure.
"""

from __future__ import annotations

import argparse
import platform as _platform
import re
import shutil
import subprocess
import sys
from importlib import metadata
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SOURCE = REPO / "blender_addon"
THIRD_PARTY = ("opencv-python-headless", "scipy", "tqdm")

# Blender platform name -> pip --platform tags
PLATFORMS = {
    "linux-x64": ["manylinux_2_28_x86_64", "manylinux_2_17_x86_64", "manylinux2014_x86_64"],
    "linux-arm64": ["manylinux_2_28_aarch64", "manylinux_2_17_aarch64", "manylinux2014_aarch64"],
    "windows-x64": ["win_amd64"],
    "macos-arm64": ["macosx_11_0_arm64", "macosx_12_0_arm64", "macosx_14_0_arm64"],
    "macos-x64": ["macosx_10_9_x86_64", "macosx_10_13_x86_64", "macosx_10_16_x86_64"],
}


def this_platform() -> str:
    machine = _platform.machine().lower()
    arch = "arm64" if machine in ("arm64", "aarch64") else "x64"
    system = {"linux": "linux", "darwin": "macos", "windows": "windows"}[_platform.system().lower()]
    return f"{system}-{arch}"


def blender_ext() -> Path:
    import importlib.util

    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        raise SystemExit("build_addon: bpy is not installed: cannot find Blender's extension tool")
    root = Path(list(spec.submodule_search_locations)[0])
    found = sorted(root.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not found:
        raise SystemExit(f"build_addon: blender_ext.py not found under {root}")
    return found[-1]


def run(cmd: list) -> str:
    res = subprocess.run([str(c) for c in cmd], capture_output=True, text=True)
    if res.returncode != 0:
        raise SystemExit(f"build_addon: {' '.join(map(str, cmd[:4]))} ... failed:\n{res.stdout}{res.stderr}")
    return res.stdout


def stage(out: Path, plat: str) -> Path:
    src = out / "src"
    if src.exists():
        shutil.rmtree(src)
    shutil.copytree(SOURCE, src, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "wheels"))
    wheels = src / "wheels"
    wheels.mkdir()
    run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w", wheels, REPO])
    cache = out / "wheel_cache" / plat
    cache.mkdir(parents=True, exist_ok=True)
    for name in THIRD_PARTY:
        version = metadata.version(name)
        norm = re.sub(r"[-.]+", "_", name).lower()
        have = [w for w in cache.glob("*.whl") if w.name.lower().startswith(f"{norm}-{version}-")]
        if not have:
            cmd = [sys.executable, "-m", "pip", "download", "--quiet", "--no-deps", "--only-binary=:all:",
                   "--python-version", "3.11", "--implementation", "cp", "-d", cache, f"{name}=={version}"]
            for tag in PLATFORMS[plat]:
                cmd += ["--platform", tag]
            run(cmd)
            have = [w for w in cache.glob("*.whl") if w.name.lower().startswith(f"{norm}-{version}-")]
        if not have:
            raise SystemExit(f"build_addon: no wheel of {name}=={version} for {plat}")
        shutil.copy2(have[0], wheels / have[0].name)
    manifest = src / "blender_manifest.toml"
    names = sorted(w.name for w in wheels.glob("*.whl"))
    text = manifest.read_text()
    listing = "wheels = [\n" + "".join(f'    "./wheels/{n}",\n' for n in names) + "]\n"
    text = re.sub(r"^wheels = \[\]\n", listing + f'platforms = ["{plat}"]\n', text, flags=re.M)
    manifest.write_text(text)
    return src


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=REPO / "build" / "addon", help="build folder")
    ap.add_argument("--platform", default=this_platform(), choices=sorted(PLATFORMS))
    args = ap.parse_args(argv)
    try:
        src = stage(args.out.resolve(), args.platform)
        tool = blender_ext()
        run([sys.executable, tool, "validate", src])
        zip_path = args.out.resolve() / f"multilog-{args.platform}.zip"
        run([sys.executable, tool, "build", "--source-dir", src, "--output-filepath", zip_path])
    except SystemExit as exc:
        print(exc, file=sys.stderr)
        return 2
    print(zip_path)
    return 0


if __name__ == "__main__":
    sys.exit(main())

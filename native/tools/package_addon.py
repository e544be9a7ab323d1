"""Builds the two installable add-on archives into build/dist (or --out):

  motionclr_addon-<version>-legacy-cp<XY>-<platform>.zip     Blender 3.x-4.1 (and legacy installs
      on 4.2+): top folder `motionclr_addon` (the module name), bl_info in its __init__.py.
  motionclr-<version>-extension-cp<XY>-<platform>.zip        Blender 4.2+: blender_manifest.toml at
      the root (Extensions > Install from Disk).

Each holds the add-on's Python files, the native engine package (`motionclr/`: every module of
native/python/motionclr/*.py and the compiled module for the Python of the Blender it targets),
rigs/*.json and the default model with its MiniLM text encoder. The target Pythons are detected
(the legacy one from `--blender`, default the `blender` on PATH; the extension's from the Blender
series its manifest allows), and the build fails, not the user's install, when the native module
for one of them is missing.

    python3 native/tools/package_addon.py [--native-dir build/python/motionclr] [--out build/dist]

(--native-dir defaults to $MOTIONCLR_PYTHON_DIR/motionclr when that is set, like addon/native.py)

The script packs a module that is already built; it refuses one built with -march=native
(MOTIONCLR_NATIVE_ARCH=ON), since the zip must run on any x86-64 CPU: the portable build picks its
kernels at load (docs/cpu-dispatch.md).
"""

import argparse
import glob
import os
import re
import shutil
import subprocess
import sys
import zipfile

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
MODULE_NAME = "motionclr_addon"
# Python minor of official Blender builds, by series (blender.org release notes); 4.2 is the
# first series with extensions. Used for the extension archive's target.
BLENDER_PYTHON = {(4, 2): (3, 11), (4, 3): (3, 11), (4, 4): (3, 11), (4, 5): (3, 11), (5, 0): (3, 11),
                  (5, 1): (3, 13), (5, 2): (3, 13)}  # fmt: skip
MODELS = ("motionclr-default.safetensors", "minilm-l6-v2.safetensors", "README.md")


class PackageError(Exception):
    pass


def _platform():
    machine = os.uname().machine if hasattr(os, "uname") else "x86_64"
    arch = {"x86_64": "x64", "AMD64": "x64", "aarch64": "arm64", "arm64": "arm64"}.get(machine, machine)
    osname = {"linux": "linux", "darwin": "macos", "win32": "windows"}[sys.platform]
    return f"{osname}-{arch}"


def native_abis(native_dir):
    """Python (major, minor) of every compiled _motionclr module in the native package folder."""
    abis = {}
    for path in glob.glob(os.path.join(native_dir, "_motionclr.*")):
        m = re.search(r"\.cpython-(\d)(\d+)", os.path.basename(path)) or re.search(r"\.cp(\d)(\d+)", path)
        if m:
            abis[(int(m.group(1)), int(m.group(2)))] = path
    return abis


def build_target(native_so):
    """What the module's build was compiled for: "portable" or "native" (the library writes
    MOTIONCLR_BUILD_TARGET=<that> into the binary, ops/dispatch.h); None for a build older than
    the runtime CPU dispatch."""
    with open(native_so, "rb") as f:
        data = f.read()
    for target in ("portable", "native"):
        if b"MOTIONCLR_BUILD_TARGET=" + target.encode() in data:
            return target
    return None


def check_portable(native_so):
    """The add-on runs on artists' machines: never ship a -march=native build (it stops with an
    illegal instruction on a CPU older than the build machine's)."""
    target = build_target(native_so)
    if target == "portable":
        return
    what = (
        "was built with -march=native (MOTIONCLR_NATIVE_ARCH=ON)"
        if target == "native"
        else "predates the runtime CPU dispatch (no build-target marker)"
    )
    raise PackageError(
        f"{native_so} {what}: rebuild portable (bash native/tools/build.sh, MOTIONCLR_NATIVE_ARCH unset or OFF)"
    )


def blender_python(blender, native_dir):
    """(major, minor) of the Python inside a Blender executable, Blender's own version, and whether
    that Blender can import the compiled module of native_dir ("ok" or the error).

    Only the compiled core is imported: it is what fits one Python and not another. The package's
    Python modules import numpy, which a Blender started from here need not find (a pyenv Python
    running this script puts its own prefix first on PATH, and Debian's Blender then takes that
    prefix); the install tests load the whole package in a Blender started as an artist would."""
    expr = (
        "import sys, bpy, importlib.util as u, importlib.machinery as mach\n"
        "print('MCLR', *sys.version_info[:2], *bpy.app.version[:2])\n"
        f"d = {native_dir!r}\n"
        "try:\n"
        "    s = mach.FileFinder(d, (mach.ExtensionFileLoader, mach.EXTENSION_SUFFIXES)).find_spec('_motionclr')\n"
        "    if s is None:\n"
        "        raise ImportError('no _motionclr module for this Python')\n"
        "    m = u.module_from_spec(s); s.loader.exec_module(m); m.Engine\n"
        "    print('MCLR_IMPORT ok')\n"
        "except Exception as e:\n"
        "    print('MCLR_IMPORT', type(e).__name__, e)\n"
    )
    try:
        r = subprocess.run([blender, "-b", "--factory-startup", "--python-expr", expr], capture_output=True,
                           text=True, timeout=300)  # fmt: skip
    except FileNotFoundError as exc:
        raise PackageError(f"Blender not found: {blender} (pass --blender or --legacy-python)") from exc
    m = re.search(r"^MCLR (\d+) (\d+) (\d+) (\d+)$", r.stdout, re.M)
    imp = re.search(r"^MCLR_IMPORT (.*)$", r.stdout, re.M)
    if not m or not imp:
        raise PackageError(f"could not read the Python version of {blender}: {r.stdout[-500:]}{r.stderr[-500:]}")
    return (int(m.group(1)), int(m.group(2))), (int(m.group(3)), int(m.group(4))), imp.group(1)


def manifest_fields():
    with open(os.path.join(REPO, "blender_manifest.toml")) as f:
        text = f.read()
    fields = dict(re.findall(r'^(\w+)\s*=\s*"([^"]*)"', text, re.M))
    return text, fields


def addon_version():
    with open(os.path.join(REPO, "addon", "__init__.py")) as f:
        m = re.search(r'"version":\s*\((\d+),\s*(\d+),\s*(\d+)\)', f.read())
    return ".".join(m.groups())


def package_modules():
    """The Python files of the `motionclr` package (native/python/motionclr/*.py: __init__.py and
    its pure-Python modules), which the build copies beside the compiled module."""
    names = sorted(os.path.basename(p) for p in glob.glob(os.path.join(REPO, "native", "python", "motionclr", "*.py")))
    if "__init__.py" not in names:
        raise PackageError("native/python/motionclr/__init__.py is missing")
    return names


def _files(native_so, native_dir):
    """(archive-relative path, source path) of everything the add-on ships."""
    out = []
    for path in sorted(glob.glob(os.path.join(REPO, "addon", "*.py"))):
        out.append((os.path.basename(path), path))
    for name in package_modules():
        path = os.path.join(native_dir, name)
        if not os.path.isfile(path):
            raise PackageError(
                f"{native_dir} lacks motionclr/{name} of native/python/motionclr: rebuild (native/tools/build.sh)"
            )
        out.append((f"motionclr/{name}", path))
    out.append((f"motionclr/{os.path.basename(native_so)}", native_so))
    rigs = sorted(glob.glob(os.path.join(REPO, "rigs", "*.json")))
    if not rigs:
        raise PackageError("rigs/*.json is empty: the bone-map presets are missing")
    out += [(f"rigs/{os.path.basename(p)}", p) for p in rigs]
    for name in MODELS:
        path = os.path.join(REPO, "models", name)
        if not os.path.isfile(path):
            raise PackageError(f"models/{name} is missing (the MiniLM encoder is made by the build set-up)")
        out.append((f"models/{name}", path))
    return out


def _write_zip(path, prefix, files, extra=()):
    tmp = path + ".tmp"
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED, compresslevel=6) as z:
        for rel, src in files:
            z.write(src, prefix + rel, compress_type=zipfile.ZIP_STORED if rel.endswith(".safetensors") else None)
        for rel, text in extra:
            z.writestr(prefix + rel, text)
    os.replace(tmp, path)
    return path


def build(native_dir, out_dir, legacy_python, extension_python):
    abis = native_abis(native_dir)
    if not os.path.isfile(os.path.join(native_dir, "__init__.py")) or not abis:
        raise PackageError(f"no built native module in {native_dir} (build the _motionclr target first)")
    have = ", ".join(f"cp{a}{b}" for a, b in sorted(abis)) or "none"
    for what, py in (("legacy", legacy_python), ("extension", extension_python)):
        if py not in abis:
            raise PackageError(
                f"the {what} archive needs the native module for Python {py[0]}.{py[1]}, but {native_dir} has {have}: "
                f"build _motionclr with -DPython3_EXECUTABLE pointing at a Python {py[0]}.{py[1]}"
            )
    for py in {legacy_python, extension_python}:
        check_portable(abis[py])
    version = addon_version()
    manifest_text, fields = manifest_fields()
    if fields.get("version") != version:
        raise PackageError(f"blender_manifest.toml version {fields.get('version')} != bl_info version {version}")
    os.makedirs(out_dir, exist_ok=True)
    plat = _platform()
    lp, ep = legacy_python, extension_python
    legacy = _write_zip(
        os.path.join(out_dir, f"{MODULE_NAME}-{version}-legacy-cp{lp[0]}{lp[1]}-{plat}.zip"),
        MODULE_NAME + "/",
        _files(abis[lp], native_dir),
    )
    extension = _write_zip(
        os.path.join(out_dir, f"{fields['id']}-{version}-extension-cp{ep[0]}{ep[1]}-{plat}.zip"),
        "",
        _files(abis[ep], native_dir),
        extra=(("blender_manifest.toml", manifest_text),),
    )
    return legacy, extension


def main(argv=None):
    p = argparse.ArgumentParser(description="Build the legacy and extension zips of the MotionCLR add-on")
    # The same build the add-on loads from a checkout (addon/native.py): $MOTIONCLR_PYTHON_DIR, else build/python.
    default_native = os.path.join(
        os.environ.get("MOTIONCLR_PYTHON_DIR") or os.path.join(REPO, "build", "python"), "motionclr"
    )
    p.add_argument("--native-dir", default=default_native)
    p.add_argument("--out", default=os.path.join(REPO, "build", "dist"))
    p.add_argument("--blender", default=shutil.which("blender") or "blender", help="Blender the legacy zip targets")
    p.add_argument("--legacy-python", help="X.Y instead of asking --blender")
    p.add_argument("--extension-python", help="X.Y; default: the Python of the oldest series the manifest allows")
    args = p.parse_args(argv)
    try:
        if args.legacy_python:
            legacy_py = tuple(int(x) for x in args.legacy_python.split("."))
        else:
            legacy_py, series, imported = blender_python(args.blender, os.path.abspath(args.native_dir))
            print(
                f"legacy target: Blender {series[0]}.{series[1]} at {args.blender}, Python {legacy_py[0]}.{legacy_py[1]}"
            )
            if imported != "ok" and legacy_py in native_abis(args.native_dir):
                raise PackageError(f"Blender {series[0]}.{series[1]} cannot load {args.native_dir}: {imported}")
        if args.extension_python:
            ext_py = tuple(int(x) for x in args.extension_python.split("."))
        else:
            _, fields = manifest_fields()
            lo = tuple(int(x) for x in fields["blender_version_min"].split(".")[:2])
            ext_py = BLENDER_PYTHON[lo]
        legacy, extension = build(args.native_dir, args.out, legacy_py, ext_py)
    except PackageError as exc:
        print(f"package_addon: error: {exc}", file=sys.stderr)
        return 1
    for path in (legacy, extension):
        print(f"wrote {path} ({os.path.getsize(path) / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

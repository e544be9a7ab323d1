"""Packaging: build the zips, install the legacy one into a Blender with temporary user folders
(Preferences > Install), enable it and generate with what the zip ships (no checkout paths)."""

import json
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile

import bpy
from addon_case import HERE, REPO, AddonTestCase
from test_cli import blender_binary


def _python():
    exe = sys.executable
    return exe if exe and "python" in os.path.basename(exe) else shutil.which("python3")


_packaged = {}


def _package():
    """Runs the packaging command once per test run; returns (rc, output, dist folder)."""
    if not _packaged:
        dist = tempfile.mkdtemp(prefix="motionclr-dist-")
        r = subprocess.run([_python(), os.path.join(REPO, "native", "tools", "package_addon.py"), "--out", dist],
                           capture_output=True, text=True, timeout=900)  # fmt: skip
        _packaged.update(rc=r.returncode, output=r.stdout + r.stderr, dist=dist)
    return _packaged


def tearDownModule():
    if _packaged:
        shutil.rmtree(_packaged["dist"], ignore_errors=True)


class InstallTest(AddonTestCase):
    @classmethod
    def setUpClass(cls):
        p = _package()
        cls.package_rc, cls.package_output, cls.dist = p["rc"], p["output"], p["dist"]

    def _zip(self, kind):
        self.assertEqual(self.package_rc, 0, self.package_output)
        found = [f for f in os.listdir(self.dist) if f"-{kind}-" in f and f.endswith(".zip")]
        self.assertEqual(len(found), 1, found)
        return os.path.join(self.dist, found[0])

    def test_archives_hold_what_the_addon_needs(self):
        with zipfile.ZipFile(self._zip("legacy")) as z:
            names = set(z.namelist())
        self.assertIn("motionclr_addon/__init__.py", names)
        self.assertIn("motionclr_addon/models/motionclr-default.safetensors", names)
        self.assertIn("motionclr_addon/models/minilm-l6-v2.safetensors", names)
        self.assertTrue(any(n.startswith("motionclr_addon/motionclr/_motionclr.cpython-") for n in names))
        # The package's Python modules ship with its compiled core (native/python/motionclr/*.py).
        package = sorted(
            f for f in os.listdir(os.path.join(REPO, "native", "python", "motionclr")) if f.endswith(".py")
        )
        self.assertIn("plans.py", package)
        for name in package:
            self.assertIn(f"motionclr_addon/motionclr/{name}", names)
        self.assertTrue(any(n.startswith("motionclr_addon/rigs/") and n.endswith(".json") for n in names))
        self.assertFalse(any("__pycache__" in n for n in names))
        with zipfile.ZipFile(self._zip("extension")) as z:
            names = set(z.namelist())
            manifest = z.read("blender_manifest.toml").decode()
        self.assertIn("__init__.py", names)
        self.assertIn('id = "motionclr"', manifest)
        self.assertTrue(any(n.startswith("motionclr/_motionclr.cpython-311") for n in names))
        self.assertTrue(all(f"motionclr/{name}" in names for name in package), package)

    def _script(self, script, *args):
        """Runs a script the way this lane runs Blender: the executable in -b, or PyPI's bpy module."""
        blender = blender_binary()
        if blender is not None:
            return [blender, "-b", "--factory-startup", "--python-exit-code", "1", "-noaudio", "--python", script,
                    "--", *args]  # fmt: skip
        return [_python(), script, "--", *args]

    def test_install_enable_generate(self):
        env = dict(os.environ)
        env.pop("MOTIONCLR_PYTHON_DIR", None)
        env["BLENDER_USER_SCRIPTS"] = os.path.join(self.tmp, "scripts")
        env["BLENDER_USER_CONFIG"] = os.path.join(self.tmp, "config")
        cmd = self._script(os.path.join(HERE, "install_check.py"), self._zip("legacy"))
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env, cwd=self.tmp)
        self.assertEqual(r.returncode, 0, r.stdout[-3000:] + r.stderr[-3000:])
        line = next(ln for ln in r.stdout.splitlines() if ln.startswith("INSTALL_REPORT "))
        report = json.loads(line.split(" ", 1)[1])
        installed = os.path.join(self.tmp, "scripts", "addons", "motionclr_addon")
        self.assertTrue(report["enabled"])
        self.assertEqual(report["prefs_threads"], 0)
        self.assertTrue(report["addon_file"].startswith(installed), report)
        self.assertTrue(report["native_file"].startswith(installed), report)  # the vendored engine
        self.assertTrue(report["model"].startswith(installed), report)  # the packaged model
        self.assertEqual(report["result"], ["FINISHED"])
        self.assertEqual(report["frames"], 30)
        # The installed add-on's cli.py works on its own (not enabled: factory startup).
        out = os.path.join(self.tmp, "installed_cli.blend")
        cmd = self._script(os.path.join(installed, "cli.py"), "--prompt", "a person bows", "--armature", "preview",
                           "--out", out, "--seconds", "1.5", "--steps", "3")  # fmt: skip
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env, cwd=self.tmp)
        self.assertEqual(r.returncode, 0, r.stdout[-3000:] + r.stderr[-3000:])
        self.assertIn(f"wrote {out}", r.stdout)
        self.assertTrue(os.path.isfile(os.path.join(self.tmp, "installed_cli.npy")))


class ExtensionInstallTest(InstallTest):
    """Blender 4.2+ only (the PyPI bpy lane): the extension zip through Install from Disk."""

    def test_install_enable_generate(self):
        if bpy.app.version < (4, 2, 0):
            self.skipTest("extensions need Blender 4.2+")
        env = dict(os.environ)
        env.pop("MOTIONCLR_PYTHON_DIR", None)
        for var in ("RESOURCES", "CONFIG", "SCRIPTS", "EXTENSIONS"):
            env[f"BLENDER_USER_{var}"] = os.path.join(self.tmp, var.lower())
        r = subprocess.run([_python(), os.path.join(HERE, "extension_check.py"), self._zip("extension")],
                           capture_output=True, text=True, timeout=600, env=env, cwd=self.tmp)  # fmt: skip
        self.assertEqual(r.returncode, 0, r.stdout[-3000:] + r.stderr[-3000:])
        line = next(ln for ln in r.stdout.splitlines() if ln.startswith("EXTENSION_REPORT "))
        report = json.loads(line.split(" ", 1)[1])
        installed = os.path.join(self.tmp, "extensions", "user_default", "motionclr")
        self.assertEqual(report["install"], ["FINISHED"])
        self.assertTrue(report["enabled"])
        for key in ("addon_file", "native_file", "model"):
            self.assertTrue(report[key].startswith(installed), (key, report))
        self.assertFalse(report["user_dir"].startswith(installed), report)  # never inside the extension
        self.assertEqual(report["result"], ["FINISHED"])
        self.assertEqual(report["frames"], 30)

    def test_archives_hold_what_the_addon_needs(self):
        self.skipTest("checked by InstallTest")

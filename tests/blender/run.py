"""Runs the Blender test lane: every tests/blender/test_*.py, inside Blender (unittest).

    blender -b --factory-startup --python-exit-code 1 -noaudio --python tests/blender/run.py [-- -k PATTERN] [-v]
    python tests/blender/run.py            (PyPI's `bpy` module, same tests)

The add-on package (addon/ of this checkout) is loaded under the name `motionclr_addon`, the
name the legacy zip installs it as, before discovery; tests import it from sys.modules. Exits 1
when any test fails or errors.
"""

import argparse
import os
import sys
import unittest

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(HERE))


def main():
    if "--" in sys.argv:
        argv = sys.argv[sys.argv.index("--") + 1 :]
    elif os.path.basename(sys.argv[0]).startswith("blender"):
        argv = []  # inside Blender, without "--": the rest of argv is Blender's own
    else:
        argv = sys.argv[1:]  # python tests/blender/run.py (PyPI bpy)
    parser = argparse.ArgumentParser(prog="tests/blender/run.py")
    parser.add_argument("-k", dest="pattern", action="append", default=[], help="only tests whose id contains this")
    parser.add_argument("-v", dest="verbose", action="store_true")
    args = parser.parse_args(argv)

    if HERE not in sys.path:
        sys.path.insert(0, HERE)  # the tests' own helpers (addon_case.py, rig_builders.py)
    import addon_case

    addon_case.load_addon()
    suite = unittest.defaultTestLoader.discover(HERE, pattern="test_*.py", top_level_dir=HERE)
    if args.pattern:
        suite = unittest.TestSuite(t for t in _flatten(suite) if any(p in t.id() for p in args.pattern))
    result = unittest.TextTestRunner(verbosity=2 if args.verbose else 1, stream=sys.stdout).run(suite)
    sys.stdout.flush()
    ok = result.wasSuccessful() and result.testsRun > 0
    if result.testsRun == 0:
        print("no tests ran")
    sys.exit(0 if ok else 1)


def _flatten(suite):
    for t in suite:
        if isinstance(t, unittest.TestSuite):
            yield from _flatten(t)
        else:
            yield t


if __name__ == "__main__":
    main()

"""`magic-mj` run from a test: in a fresh process (what a shell does) or in this one (no Python
start and imports, ~4 s a command)."""

import os
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]


def cli(*args, timeout=300):
    """`magic-mj ARGS` in a fresh process from the repository root: the CompletedProcess."""
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    return subprocess.run([sys.executable, "-m", "magic_mj.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, env=env, timeout=timeout)  # fmt: skip


def main_in_process(capsys, *args):
    """`magic-mj ARGS` in this process: (exit status, stdout, stderr). An exception that escapes
    `main` fails the test, as a traceback would in a shell."""
    from magic_mj import cli as cli_lib

    capsys.readouterr()
    try:
        rc = cli_lib.main([str(a) for a in args])
    except SystemExit as e:  # tyro: --help (0) and parse errors (2)
        rc = e.code
    out = capsys.readouterr()
    return rc, out.out, out.err

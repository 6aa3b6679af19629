"""Importing flexjax's MJX and Brax users keeps mjx's Warp notice off stdout."""

import subprocess
import sys


def test_no_warp_notice_on_stdout():
    # reach imports brax (which imports mjx); ppo and mjx_arm go through import_mjx
    code = ("import flexjax.rl.envs.reach, flexjax.rl.agents.ppo\n"
            "from flexjax._util.mjx_import import import_mjx\n"
            "assert import_mjx() is import_mjx() and hasattr(import_mjx(), 'put_model')\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == "", proc.stdout
    # without the wrapper the same import prints it (so this test can fail)
    raw = subprocess.run([sys.executable, "-c", "import brax.envs.base"], capture_output=True, text=True, check=False)
    try:
        import warp  # noqa: F401
    except ImportError:
        assert "Failed to import warp" in raw.stdout

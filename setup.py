"""The package build: setuptools (pyproject.toml), and deeplo's numba kernels compiled into the built package
(`deeplo.odometry.precompile`), so that the first run of an install loads them instead of compiling them."""

from __future__ import annotations

import os
import subprocess
import sys

from setuptools import setup
from setuptools.command.build_py import build_py


class BuildWithKernels(build_py):
    """``build_py``, then the kernels compiled into numba's cache in the build folder (not for editable installs,
    whose source tree keeps its own cache). A failure is a warning: the kernels then compile at first use."""

    def run(self) -> None:
        super().run()
        if self.editable_mode:
            return
        env = {key: value for key, value in os.environ.items() if key != "NUMBA_CACHE_DIR"}
        env["PYTHONPATH"] = os.path.abspath(self.build_lib)
        done = subprocess.run([sys.executable, "-m", "deeplo.odometry.precompile"], cwd=self.build_lib, env=env)
        if done.returncode:
            self.warn("deeplo's numba kernels were not compiled into the build; they compile at first use")


setup(cmdclass={"build_py": BuildWithKernels})

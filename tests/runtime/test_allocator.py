"""The allocator setting: large freed blocks are reused, not unmapped and faulted back in page by page."""

from __future__ import annotations

import platform
import subprocess
import sys

import pytest

from tests.helpers import REPO

FAULTS = """
import resource, sys
import torch
from deeplo.runtime.allocator import keep_freed_memory
torch.set_num_threads(1)
if sys.argv[1] == "keep":
    assert keep_freed_memory() and keep_freed_memory()  # set, and a second call changes nothing
torch.ones(12_500_000).sum()  # 50 MB of float32, allocated and freed once before counting
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(30):
    torch.ones(12_500_000).sum()
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def page_faults(mode: str) -> int:
    """Minor page faults of thirty 50 MB tensors made and freed in a fresh interpreter."""
    result = subprocess.run([sys.executable, "-c", FAULTS, mode], capture_output=True, text=True, cwd=REPO, check=True)
    return int(result.stdout)


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="the setting is glibc's")
def test_kept_memory_serves_large_allocations_without_page_faults():
    default, kept = page_faults("default"), page_faults("keep")
    assert default > 30 * 10_000  # each 50 MB block mapped afresh: about 12,000 pages each
    assert kept < default / 2  # measured: the pages of 1 to 9 of the 30 blocks (15 runs), then none

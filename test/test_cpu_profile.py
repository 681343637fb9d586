"""The second CPU profile (test/cpu_profile.py) takes effect in every library it names.

A child process started with the ``lower`` settings reports what each library chose: torch's
ATen capability, oneDNN's ISA (its verbose log), MKL's code path (its verbose log), numpy's
dispatch table, OpenCV's hardware support, and the thread counts of torch, OpenCV and OpenBLAS.
When the suite itself runs under ``lower`` (``G3T_CPU_PROFILE``), this process is checked too.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

sys.path.insert(0, os.path.dirname(__file__))
import cpu_profile  # noqa: E402  (test helper beside this file)

PROBE = r"""
import ctypes, glob, json, os
import cv2, numpy, torch
from numpy._core._multiarray_umath import __cpu_features__
libs = glob.glob(os.path.join(os.path.dirname(numpy.__file__), os.pardir, "numpy.libs", "libscipy_openblas*.so"))
openblas = ctypes.CDLL(libs[0]).scipy_openblas_get_num_threads64_() if libs else None
a = torch.ones(64, 64)
a @ a                                 # MKL's verbose line
torch.ones(1, 8, 32, 32).to_mkldnn()  # oneDNN's
print("PROBE " + json.dumps({
    "aten": torch.backends.cpu.get_cpu_capability(), "torch_threads": torch.get_num_threads(),
    "cv_threads": cv2.getNumThreads(), "cv_avx2": cv2.checkHardwareSupport(11), "cv_fma3": cv2.checkHardwareSupport(12),
    "cv_line": cv2.getCPUFeaturesLine(), "numpy": {k: bool(v) for k, v in __cpu_features__.items()},
    "openblas_threads": openblas}))
"""

ISA_RANK = {"AVX": 1, "AVX2": 2, "AVX-512": 3}


def _probe(env: dict) -> tuple[dict, str]:
    out = subprocess.run([sys.executable, "-c", PROBE], env={**os.environ, **env, "MKL_VERBOSE": "1",
                                                             "ONEDNN_VERBOSE": "1"},
                         capture_output=True, text=True, timeout=120, check=True).stdout
    report = next(line for line in out.splitlines() if line.startswith("PROBE "))
    return json.loads(report[len("PROBE "):]), out


def _mkl_isa(log: str) -> int:
    """The ISA rank MKL's verbose version line names (0: its generic path, as on AMD CPUs)."""
    line = next(line for line in log.splitlines() if line.startswith("MKL_VERBOSE oneMKL"))
    if "AVX-512" in line or "AVX512" in line:
        return 3
    return 2 if "AVX2" in line else 1 if "(Intel(R) AVX)" in line else 0


def test_the_lower_profile_takes_effect_in_every_library():
    env = cpu_profile.profile_env("lower")
    isa = cpu_profile.lower_isa()
    report, log = _probe(env)
    assert report["aten"] == ("AVX2" if isa == "AVX2" else "DEFAULT")
    onednn = next(line for line in log.splitlines() if ",isa:" in line)
    assert onednn.rsplit(",isa:", 1)[1].strip() == f"Intel {isa}"
    assert _mkl_isa(log) <= ISA_RANK[isa]
    numpy_on = report["numpy"]
    if isa == "AVX2":
        assert not any(on for name, on in numpy_on.items() if name.startswith("AVX512") or name == "X86_V4")
        assert "AVX512" not in "".join(t for t in report["cv_line"].split() if t.startswith("*")
                                       and not t.endswith("?"))
    else:
        assert not numpy_on["X86_V3"] and not report["cv_avx2"] and not report["cv_fma3"]
    assert report["torch_threads"] == 1 and report["cv_threads"] == 1
    assert report["openblas_threads"] in (None, 1)


@pytest.mark.skipif(os.environ.get("G3T_CPU_PROFILE") != "lower", reason="the suite runs natively")
def test_this_run_is_under_the_lower_profile():
    import cv2
    import torch
    from numpy._core._multiarray_umath import __cpu_features__

    assert torch.get_num_threads() == 1 and cv2.getNumThreads() == 1
    if cpu_profile.lower_isa() == "AVX":
        assert torch.backends.cpu.get_cpu_capability() == "DEFAULT" and not __cpu_features__["X86_V3"]
    else:
        assert torch.backends.cpu.get_cpu_capability() == "AVX2" and not __cpu_features__["AVX512F"]

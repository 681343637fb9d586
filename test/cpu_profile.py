"""The CPU profiles the suite runs under, so that last-bit assumptions fail here before users meet them.

    python test/cpu_profile.py env PROFILE      # KEY=VALUE lines for `env` (what `make test CPU_PROFILE=...` uses)
    python test/cpu_profile.py describe PROFILE # the same, with what each setting does on this machine

``native``: every library picks its kernels for this CPU and its own thread count (no settings).

``lower``: every numeric library one instruction-set level below this CPU, on one thread:

* on a CPU with AVX-512: AVX2 (torch's ATen ``avx2``, MKL and oneDNN ``AVX2``, numpy's X86_V4 /
  AVX-512 dispatch groups and OpenCV's AVX-512 features off): what an AMD EPYC without AVX-512 runs;
* on a CPU with AVX2 but no AVX-512: AVX (ATen ``default``, MKL and oneDNN ``AVX``, numpy's X86_V3
  group and OpenCV's AVX2 / FMA3 off);
* and one thread for OpenMP (torch, oneDNN), MKL, OpenBLAS (numpy, scipy) and OpenCV, which changes
  the summation order of every parallel reduction.

``OPENBLAS_CORETYPE`` / ``OPENBLAS_L2_SIZE`` are left as the machine sets them: they guard against
wrong results on some processors, so OpenBLAS's own kernel choice is beyond the profile.  Whether
each setting took effect is checked by ``test/test_cpu_profile.py`` in the run it applies to (the
suite exports ``G3T_CPU_PROFILE``).  aarch64 is not covered (no ARM machine is reachable here).
"""
from __future__ import annotations

import sys

PROFILES = ("native", "lower")
ONE_THREAD = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
              "OPENCV_FOR_THREADS_NUM": "1"}


def numpy_features() -> dict[str, bool]:
    """numpy's runtime CPU feature table (name -> found and enabled)."""
    from numpy._core._multiarray_umath import __cpu_features__

    return dict(__cpu_features__)


def opencv_features() -> list[str]:
    """OpenCV's dispatched features that this CPU has (``cv2.getCPUFeaturesLine``: ``*`` marks a
    dispatched feature, ``?`` one the CPU lacks)."""
    import cv2

    return [t.lstrip("*") for t in cv2.getCPUFeaturesLine().split() if t.startswith("*") and not t.endswith("?")]


def has_avx512() -> bool:
    """The CPU has AVX-512 (Skylake-X level), read from the kernel (numpy's own table shows what a
    profile left enabled, not what the CPU has)."""
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            flags = next((line.split(":", 1)[1].split() for line in cpuinfo if line.startswith("flags")), [])
    except OSError:
        return bool(numpy_features().get("AVX512_SKX"))
    return {"avx512f", "avx512bw", "avx512vl", "avx512dq"} <= set(flags)


def lower_isa() -> str:
    """The instruction set ``lower`` runs the libraries at on this CPU: "AVX2" or "AVX"."""
    return "AVX2" if has_avx512() else "AVX"


def profile_env(profile: str) -> dict[str, str]:
    """The environment settings of ``profile`` on this machine."""
    if profile == "native":
        return {}
    if profile != "lower":
        raise ValueError(f"unknown CPU profile {profile!r} (one of {', '.join(PROFILES)})")
    if has_avx512():
        npy_off = [n for n, found in numpy_features().items() if found and (n.startswith("AVX512") or n == "X86_V4")]
        cv_off = [n for n in opencv_features() if n.startswith("AVX512")]
        isa = {"ATEN_CPU_CAPABILITY": "avx2", "MKL_ENABLE_INSTRUCTIONS": "AVX2", "ONEDNN_MAX_CPU_ISA": "AVX2"}
    else:
        npy_off = ["X86_V3"]
        cv_off = ["AVX2", "FMA3"]
        isa = {"ATEN_CPU_CAPABILITY": "default", "MKL_ENABLE_INSTRUCTIONS": "AVX", "ONEDNN_MAX_CPU_ISA": "AVX"}
    env = {**isa, **ONE_THREAD}
    if npy_off:
        env["NPY_DISABLE_CPU_FEATURES"] = ",".join(npy_off)
    if cv_off:
        env["OPENCV_CPU_DISABLE"] = ",".join(cv_off)
    return {**env, "G3T_CPU_PROFILE": profile}


def main(argv: list[str]) -> int:
    if len(argv) != 2 or argv[0] not in ("env", "describe") or argv[1] not in PROFILES:
        print(f"usage: cpu_profile.py env|describe {'|'.join(PROFILES)}", file=sys.stderr)
        return 2
    env = profile_env(argv[1])
    if argv[0] == "describe":
        print(f"CPU profile {argv[1]}: " + (f"libraries at {lower_isa()}, one thread" if env else
                                             "the libraries' own kernels and threads"))
    for key, value in env.items():
        print(f"{key}={value}" if argv[0] == "env" else f"  {key}={value}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

"""The optional compiled kernels (certgrid.fusion._raykernel, laser and sonar; _voxelkernel, voxels;
certgrid.readers._textkernel, the decimal numbers of text logs); the rest is in pyproject.toml.

Built where a C compiler exists; where none does (or the build fails), the install goes on
without it and certgrid runs its numpy path, which gives the same maps (docs/install.md).
"""

import sys

from setuptools import Extension, setup

# -ffp-contract=off: no fused multiply-add, so the kernel rounds as numpy does (bit-identical maps);
# -fno-trapping-math: no floating-point trap is relied on, so loops with comparisons (clips) vectorise
# (every operation still rounds as IEEE 754 says: the same floats); -fno-math-errno: sqrt is one instruction
# (the kernel reads no errno; the laser code compiles to the same instructions), so the cone loops vectorise
FLAGS = (
    ["/O2", "/fp:precise"]
    if sys.platform == "win32"
    else ["-O3", "-ffp-contract=off", "-fno-trapping-math", "-fno-math-errno"]
)

setup(
    ext_modules=[
        Extension(
            "certgrid.fusion._raykernel",
            ["fusion/_raykernel.c"],
            extra_compile_args=FLAGS,
            libraries=[] if sys.platform == "win32" else ["m"],  # cos, sin
            optional=True,
        ),
        Extension("certgrid.fusion._voxelkernel", ["fusion/_voxelkernel.c"], extra_compile_args=FLAGS, optional=True),
        Extension("certgrid.readers._textkernel", ["readers/_textkernel.c"], extra_compile_args=FLAGS, optional=True),
    ]
)

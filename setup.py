"""Build of the compiled libraries (metadata lives in pyproject.toml).

``spikingsim/simulation/_simkernel*.so`` (the simulation kernel, loaded by
``spikingsim/simulation/kernel.py``) and ``spikingsim/diagnosis/_features*.so`` (the diagnosis's
per-pixel ISI features, loaded by ``spikingsim/diagnosis/statistics.py``) are plain C11 shared
libraries (no Python C-API, no torch headers) loaded with ctypes. pip compiles it at install time -- ``pip install
-e .`` and ``pip install .`` / wheel builds alike -- so nothing compiles at run time. In a bare
checkout, ``python setup.py build_ext --inplace`` builds it in place.
"""
import sys

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext


class CLibraryBuildExt(build_ext):
    """Build the extensions as ctypes libraries: it exports C functions, not a PyInit_ symbol."""

    def get_export_symbols(self, ext):
        return []


ext_modules = []
if sys.platform != "win32":  # pthreads; elsewhere the torch engine runs (spikingsim.simulation.kernel.available() is False)
    ext_modules.append(Extension(
        "spikingsim.simulation._simkernel",
        sources=["spikingsim/simulation/csrc/simkernel.c"],
        depends=["spikingsim/simulation/csrc/simkernel.h", "spikingsim/simulation/csrc/simkernel_impl.h"],
        # -ffp-contract=off: the scalar and AVX2 builds of one source must round identically
        extra_compile_args=["-std=c11", "-O3", "-ffp-contract=off", "-fno-math-errno"],
        libraries=["m", "pthread"],
        optional=True,  # no C compiler: the install still works, with the pure-torch engine
    ))
    ext_modules.append(Extension(
        "spikingsim.diagnosis._features",
        sources=["spikingsim/diagnosis/csrc/features.c"],
        # -ffp-contract=off: identical bits to the numpy reference in statistics.py;
        # -fno-trapping-math lets its branch-free selects vectorise (results unchanged)
        extra_compile_args=["-std=c11", "-O3", "-ffp-contract=off", "-fno-math-errno", "-fno-trapping-math",
                            "-Wno-psabi"],
        libraries=["pthread"],
        optional=True,  # no C compiler: statistics.py uses its numpy reference
    ))

setup(ext_modules=ext_modules, cmdclass={"build_ext": CLibraryBuildExt})

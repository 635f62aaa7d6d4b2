"""Build of the compiled simulation kernel (metadata lives in pyproject.toml).

``spikingsim/simulation/_simkernel*.so`` is a plain C11 shared library (no Python C-API, no torch headers)
that ``spikingsim/simulation/kernel.py`` loads with ctypes. pip compiles it at install time -- ``pip install
-e .`` and ``pip install .`` / wheel builds alike -- so nothing compiles at run time. In a bare
checkout, ``python setup.py build_ext --inplace`` builds it in place.
"""
import sys

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext


class CLibraryBuildExt(build_ext):
    """Build the extension as a ctypes library: it exports C functions, not a PyInit_ symbol."""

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

setup(ext_modules=ext_modules, cmdclass={"build_ext": CLibraryBuildExt})

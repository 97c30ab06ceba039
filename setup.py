"""The compiled stepping core of the master, built with the package when a C compiler is there.

Everything else is declared in pyproject.toml. The extension is optional: without a compiler the
install still succeeds and the master steps with its Python loop (and says so once).
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "orchestrator.cosim._stepper",
            sources=["orchestrator/cosim/_stepper.c"],
            extra_compile_args=["-O2", "-ffp-contract=off", "-Wall", "-Wextra", "-Werror"],
            optional=True,
        )
    ]
)

"""The scripts beside the package (``dsbeam_control/benchmarks``), loaded as modules by tests."""

import importlib.util
import os

BENCHMARKS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                          'benchmarks')


def load_script(name):
    """The module of ``benchmarks/<name>.py``, loaded afresh."""
    spec = importlib.util.spec_from_file_location(name, os.path.join(BENCHMARKS, name + '.py'))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module

"""Compiled kernels of granular (Cython).

Ship ``.pxd`` files so that users can write boundaries and collision rules in
Cython that run at full speed: ``from granular_ext._boundaries cimport Boundary``
and ``from granular_ext._rules cimport CollisionRule``; build them with
``include_dirs=[granular_ext.get_include(), numpy.get_include()]``.
"""
import os


def get_include():
    """Directory holding the ``.pxd`` files (give it to cythonize's include_path)."""
    return os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

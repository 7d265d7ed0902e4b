"""HAARN pipeline. Importing the package first pins the numeric libraries' CPU dispatch (:mod:`.numerics`), so that
every stage computes the same bits on every x86-64-v3 machine."""
from . import numerics as _numerics

_numerics.pin()

"""The effects a scene can list, by name (the keys of its ``[effects]`` table).

This is the only module that imports every effect module; the effect modules import only
:mod:`epimodel.effect` (the base class) and the mesh/kernel modules, so registering an
effect never creates an import cycle. To add an effect, subclass
:class:`epimodel.effect.Effect` and add the class here.
"""

from __future__ import annotations

from .division import Division
from .effect import Effect
from .effects import Motility
from .feedback import FeedbackMotility, Mcfl1, Mcfl2

#: effect classes by scene name, e.g. ``EFFECTS["motility"] is Motility``
EFFECTS: dict[str, type[Effect]] = {
    cls.name: cls for cls in (Motility, FeedbackMotility, Mcfl1, Mcfl2, Division)}

__all__ = ["EFFECTS"]

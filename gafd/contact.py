"""The contact model from the friction coefficient (paper Fig. 1, DESIGN.md).

=================  ==================  ============  =====================================
mu                 model               contacts k    closure sought
=================  ==================  ============  =====================================
mu < 0.1           ``frictionless``    7             form closure (frictionless points)
0.1 <= mu < 0.5    ``hard``            3             force closure, point contact w/ friction
mu >= 0.5          ``soft``            2             force closure, adds torsional friction
=================  ==================  ============  =====================================

Two hard-finger contacts cannot resist a torque about the line joining them, hence 3; a soft
finger resists it by torsional friction, hence 2.
"""

from __future__ import annotations

from dataclasses import dataclass

from gafd.quality import ContactModel, default_torsion_mm

FRICTIONLESS_BELOW = 0.1
SOFT_FROM = 0.5


@dataclass(frozen=True)
class ContactSpec:
    """The contact model of a finger/part pair.

    Attributes:
        model: "frictionless", "hard" or "soft".
        mu: static friction coefficient.
        k: number of contacts of a grasp set.
        torsion_mm: soft-finger torsional coefficient (torque per unit normal force), mm.
    """

    model: ContactModel
    mu: float
    k: int
    torsion_mm: float

    @property
    def closure(self) -> str:
        """"form" for frictionless contacts, "force" otherwise."""
        return "form" if self.model == "frictionless" else "force"


def contact_model(mu: float, patch_radius_mm: float = 3.0) -> ContactSpec:
    """The contact model, number of contacts and torsional coefficient for friction ``mu``.

    Args:
        mu: static friction coefficient (> 0).
        patch_radius_mm: radius of a soft contact's patch, mm (sets the torsional coefficient).
    """
    if not mu > 0:
        raise ValueError(f"friction coefficient must be > 0, got {mu}")
    if mu < FRICTIONLESS_BELOW:
        return ContactSpec("frictionless", float(mu), 7, 0.0)
    if mu < SOFT_FROM:
        return ContactSpec("hard", float(mu), 3, 0.0)
    return ContactSpec("soft", float(mu), 2, default_torsion_mm(mu, patch_radius_mm))

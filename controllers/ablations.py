"""Ablations of the proposed law: the same controller with one mechanism removed or changed.

Each ablation is a registered controller name (usable wherever a controller name is) whose
gains class is :class:`~controllers.proposed.ProposedGains` with other defaults, so a study
file's ``gains`` table still applies on top and the resolved configuration shows what was
ablated.

===============================  ====================================================
name                             change to the paper's law
===============================  ====================================================
``proposed-nn-off``              no NN compensator (``compensator = False``)
``proposed-sigma-off``           no ``sigma`` switching: ``alpha1 = alpha2 = 1``
``proposed-theta-fixed``         ``Theta`` fixed at ``theta0`` (``gamma = 0``)
``proposed-theta-projection``    ``Theta`` projected onto ``[2 theta0, 0] = [-100, 0]``
``proposed-eta-1e3``             NN learning rates ``eta_min, eta_max`` times 1e3
``proposed-eta-1e4``             NN learning rates times 1e4
===============================  ====================================================
"""

from __future__ import annotations

from dataclasses import dataclass

from .proposed import ProposedController, ProposedGains

__all__ = ["ABLATIONS"]

_G = ProposedGains()


@dataclass(frozen=True, kw_only=True)
class NnOffGains(ProposedGains):
    """:class:`ProposedGains` without the NN compensator."""

    compensator: bool = False


@dataclass(frozen=True, kw_only=True)
class SigmaOffGains(ProposedGains):
    """:class:`ProposedGains` with ``sigma = 1`` on both sides of ``delta`` (no switching)."""

    alpha1: float = 1.0
    alpha2: float = 1.0


@dataclass(frozen=True, kw_only=True)
class ThetaFixedGains(ProposedGains):
    """:class:`ProposedGains` with ``Theta`` held at ``theta0`` (``gamma = 0``)."""

    gamma: float = 0.0


@dataclass(frozen=True, kw_only=True)
class ThetaProjectionGains(ProposedGains):
    """:class:`ProposedGains` with ``Theta`` projected onto ``[2 theta0, 0]`` after each update."""

    theta_projection: bool = True
    theta_min: float = 2 * _G.theta0


@dataclass(frozen=True, kw_only=True)
class Eta1e3Gains(ProposedGains):
    """:class:`ProposedGains` with the NN learning rates times 1e3."""

    eta_min: float = 1e3 * _G.eta_min
    eta_max: float = 1e3 * _G.eta_max


@dataclass(frozen=True, kw_only=True)
class Eta1e4Gains(ProposedGains):
    """:class:`ProposedGains` with the NN learning rates times 1e4."""

    eta_min: float = 1e4 * _G.eta_min
    eta_max: float = 1e4 * _G.eta_max


def _document(cls: type) -> None:
    """Give an ablation's gains class the parameters of :class:`ProposedGains` (units included)."""
    doc = ProposedGains.__doc__
    cls.__doc__ = cls.__doc__.strip() + "\n\n    " + doc[doc.index("Parameters\n"):].rstrip() + "\n    "


for _cls in (NnOffGains, SigmaOffGains, ThetaFixedGains, ThetaProjectionGains, Eta1e3Gains, Eta1e4Gains):
    _document(_cls)


def _variant(name: str, gains_class: type, class_name: str) -> type:
    """A :class:`ProposedController` subclass named ``name`` whose gains class is ``gains_class``.

    ``gains_type`` makes the base class default to the ablated gains and refuse plain
    :class:`ProposedGains`, which would silently undo the ablation; the registry record reads
    it (:attr:`controllers.registry.ControllerRecord.gains_type`).
    """
    summary = gains_class.__doc__.strip().splitlines()[0].rstrip(".")
    doc = (f"``{name}``: the proposed controller with the gains :class:`{gains_class.__name__}`.\n\n"
           f"    That is {summary}. Parameters as :class:`ProposedController`.\n    ")
    return type(class_name, (ProposedController,), {"name": name, "gains_type": gains_class, "__doc__": doc,
                                                    "__module__": __name__, "__qualname__": class_name})


ProposedNnOff = _variant("proposed-nn-off", NnOffGains, "ProposedNnOff")
ProposedSigmaOff = _variant("proposed-sigma-off", SigmaOffGains, "ProposedSigmaOff")
ProposedThetaFixed = _variant("proposed-theta-fixed", ThetaFixedGains, "ProposedThetaFixed")
ProposedThetaProjection = _variant("proposed-theta-projection", ThetaProjectionGains, "ProposedThetaProjection")
ProposedEta1e3 = _variant("proposed-eta-1e3", Eta1e3Gains, "ProposedEta1e3")
ProposedEta1e4 = _variant("proposed-eta-1e4", Eta1e4Gains, "ProposedEta1e4")

#: Ablation name -> controller class, in table order.
ABLATIONS = {cls.name: cls for cls in (ProposedNnOff, ProposedSigmaOff, ProposedThetaFixed,
                                       ProposedThetaProjection, ProposedEta1e3, ProposedEta1e4)}
__all__ += [cls.__name__ for cls in ABLATIONS.values()]
__all__ += ["NnOffGains", "SigmaOffGains", "ThetaFixedGains", "ThetaProjectionGains", "Eta1e3Gains",
            "Eta1e4Gains"]

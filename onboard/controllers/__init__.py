"""Onboard flight controllers behind one interface (:class:`Controller`).

- :mod:`onboard.controllers.pid`: the classical cascaded controller (baseline and the
  runtime-assurance fallback).
"""

from onboard.controllers.base import Controller, MotorRpm, Reference

__all__ = ["Controller", "MotorRpm", "Reference"]

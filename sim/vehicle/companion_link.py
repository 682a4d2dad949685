"""Companion link loss: the wall time the companion was last heard, and the lost / regained transitions."""

from __future__ import annotations

import logging

from fcbridge.link.constants import HEARTBEAT_GRACE_S, mavlink
from fcbridge.link.params import ParamTable
from sim.vehicle.counters import VehicleCounters
from sim.vehicle.routing import Outbox

__all__ = ["CompanionLinkWatch"]

_MSG = mavlink


class CompanionLinkWatch:
    """Declares the companion link lost after CMP_TIMEOUT s of wall time without a frame, regained at the next one;
    a companion that sends HEARTBEATs is lost only once its heartbeat is overdue too (none for
    max(CMP_TIMEOUT, HEARTBEAT_GRACE_S)), so a crash while streaming is told within HEARTBEAT_GRACE_S; a
    companion that stops streaming on purpose (a released daemon) keeps heartbeating and is not lost.

    Each transition is logged (to ``log``, the core's logger) and told on both links by STATUSTEXT; a loss is
    counted. Nothing is lost before the companion was first heard. Times are the outbox's wall time.
    """

    def __init__(self, *, outbox: Outbox, params: ParamTable, counts: VehicleCounters, log: logging.Logger) -> None:
        self._outbox = outbox
        self._params = params
        self._n = counts
        self._log = log
        self._rx_wall: float | None = None
        self._heartbeat_wall: float | None = None
        self.lost = False

    def check(self) -> None:
        """Periodic: the link is lost once the companion has been silent longer than CMP_TIMEOUT."""
        if self._rx_wall is None or self.lost:
            return
        now, timeout = self._outbox.wall_s, self._params.value("CMP_TIMEOUT")
        heartbeat_due = self._heartbeat_wall is None or now - self._heartbeat_wall > max(timeout, HEARTBEAT_GRACE_S)
        if now - self._rx_wall > timeout and heartbeat_due:
            self.lost = True
            self._n.companion_link_losses += 1
            self._log.info("companion link lost")
            self._outbox.statustext(_MSG.MAV_SEVERITY_WARNING, "Companion link lost")

    def heard(self, heartbeat: bool = False) -> None:
        """A frame from the companion (``heartbeat``: a HEARTBEAT): it was heard now (and a lost link is regained)."""
        self._rx_wall = self._outbox.wall_s
        if heartbeat:
            self._heartbeat_wall = self._rx_wall
        if self.lost:
            self.lost = False
            self._log.info("companion link regained")
            self._outbox.statustext(_MSG.MAV_SEVERITY_INFO, "Companion link regained")

"""Watching a run live: the engine's per-tick observer that feeds a ground station.

``fleet-sim run SCENARIO --mavlink udpout:HOST:PORT [--speed X]`` opens a
:class:`fleet_sim.mavlink.LiveStream` and gives the engine a :class:`LiveView`. After
every sample tick the view

* takes the channel's frames the tick completed from its :class:`~fleet_sim.ledger.FrameBuffer`
  (the frame sink the engine's frame log writes to, next to a tlog if there is one),
  leaving out the simulated ground station's own frames (system id
  :data:`fleet_sim.mavlink.GCS_SYSTEM_ID` = 255, the id a real ground station uses
  itself: the commands, link switches and heartbeats it sends);
* builds every drone's NED position (m) and velocity (m/s) from the fleet state: the
  first two state components of each axis, in the LOCAL_POSITION_NED field of the
  axis's component (:meth:`fleet_sim.engine.Engine.frame_fields`);
* hands both to :meth:`LiveStream.observe`, which forwards the frames, adds the
  display frames (HEARTBEAT, GLOBAL_POSITION_INT, ATTITUDE per drone around the
  scenario's ``[fleet] home``) and paces the run at ``speed`` times real time.

The display frames come from the stream's own encoders: nothing of them is counted,
charged to the channel or written to the tlog, so a run with a live view has the same
results as one without. The frames need the frame log, so such a run goes tick by tick
(never through the compiled multi-tick pass).
"""

from __future__ import annotations

from .ledger import FrameBuffer
from .mavlink import GCS_SYSTEM_ID, frame_header

__all__ = ["LiveView", "open_stream"]


class LiveView:
    """An engine observer that sends each tick to a live stream.

    Parameters
    ----------
    stream : LiveStream-like
        ``observe(t_s, positions, velocities, frames)`` and ``forward(frames)``;
        positions and velocities (n_drones, 3), NED m and m/s.

    Attributes
    ----------
    frames : FrameBuffer
        The frame sink to give the engine (its ``tlog``, or one of its
        :class:`~fleet_sim.ledger.FrameSinks`).
    dropped : int
        Frames of the simulated ground station (system 255) left out of the stream.
    """

    def __init__(self, stream):
        self.stream = stream
        self.frames = FrameBuffer()
        self.dropped = 0

    def __call__(self, view) -> None:
        """The tick of ``view`` (:class:`fleet_sim.engine.TickView`): its frames and every
        drone's position and velocity at its end."""
        engine = view.engine
        pos, vel = engine.frame_fields(engine.batch.to_state(view.state.xi), engine.D)
        self.stream.observe(view.clock.t1, pos, vel, self._channel_frames())

    def finish(self) -> None:
        """Forward the frames the end of the run wrote (call after the run)."""
        self.stream.forward(self._channel_frames())

    def _channel_frames(self) -> list[tuple[float, bytes]]:
        frames = self.frames.take()
        kept = [(t, f) for t, f in frames if frame_header(f).src_system != GCS_SYSTEM_ID]
        self.dropped += len(frames) - len(kept)
        return kept


def open_stream(address: str, scenario, speed: float = 1.0):
    """The :class:`~fleet_sim.mavlink.LiveStream` of ``scenario`` to ``address`` (its
    drones around its ``[fleet] home``), paced at ``speed`` times real time (``inf``: as
    fast as possible).

    Raises
    ------
    InputError
        On ``--mavlink`` for an address that is not one or cannot be opened, on
        ``--speed`` for a speed that is not > 0, on the scenario's ``fleet.drones``
        beyond 254 (MAVLink system ids).
    """
    from .errors import InputError
    from .mavlink import LiveStream

    try:
        return LiveStream(address, scenario.fleet.drones, home=scenario.fleet.home, speed=speed)
    except InputError as exc:
        if exc.key and exc.key.startswith("fleet."):  # the scenario's value: name its file
            raise InputError(exc.message, file=scenario.file, key=exc.key) from None
        raise

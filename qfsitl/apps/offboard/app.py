"""``qfsitl offboard``: the paper's controller as a MAVLink companion process.

Sequence, like a PX4 offboard companion: listen on ``offboard_port(instance)``, wait for the
vehicle's heartbeat, answer every state datagram with a setpoint (the stream PX4 requires
before OFFBOARD), switch to OFFBOARD, arm, then fly the mission: one answer per state
message, on the vehicle's clock. ``output="actuators"`` runs the full loop of Fig. 1 and
sends HIL_ACTUATOR_CONTROLS; ``output="attitude"`` runs the position loop only and sends
SET_ATTITUDE_TARGET (the vehicle's flight stack closes attitude).

A vehicle not settled at the mission's start pose (one started without the mission sits on
the ground) is first flown there and settled (``qfsitl.apps.offboard.approach``); the
mission's t = 0 is the estimate that settles it, and only the mission is logged and judged.

At the end it writes the same files and prints the same summary as ``qfsitl simulate``.
The vehicle is switched to AUTO.LOITER (hold) at the end of the mission and to AUTO.LAND when
interrupted, so it is never left flying without a controller. If the vehicle leaves
OFFBOARD (or is disarmed) mid-mission — a ground station switched its mode, or its failsafe
took over — the offboard says so, stops commanding it (whoever took over keeps it), writes
the partial results (``complete`` false, the check "not checked") and exits EXIT_MODE_LOST.
The vehicle heartbeats on every state change, so this is noticed within a period.

Lossy links (``lockstep``: the vehicle runs in lockstep and resends a state whose answer is
late, see ``sim_vehicle.process``): an estimate of the period answered last is answered
again with the same command, packed anew (the controller runs once per period); while the
truth of the period before is missing the answer to an estimate is withheld, so that the
vehicle's resend, which carries that truth, fills the log: every period gets its row and a
lossy flight's files equal a clean one's. Without ``lockstep`` a lost truth is a missing row.
``link_impairment`` impairs what this process sends (``qfsitl.mavlink.impairment``; counted
in ``metrics.json``).
"""

from __future__ import annotations

import gc
import signal
import socket
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.apps.offboard.approach import (
    Approach,
    SettleRule,
    approach_config,
    approach_metrics,
    at_start,
)
from qfsitl.apps.offboard.compiled_period import Answered, CompiledEstimate
from qfsitl.compose import blocks as setup
from qfsitl.control.controller import ControlOutput, FlatnessController
from qfsitl.math.rotations import quat_to_euler
from qfsitl.mavlink.codec import MavCodec
from qfsitl.mavlink.egress import ImpairedSender
from qfsitl.mavlink.ids import DEFAULT_COMPID, DEFAULT_SYSID, OFFBOARD_COMPID
from qfsitl.mavlink.impairment import ImpairmentConfig
from qfsitl.mavlink.lean import ODOMETRY, SRC_SYSTEM_AT
from qfsitl.mavlink.ports import (
    LOOPBACK,
    OFFBOARD_PORT_BASE,
    VEHICLE_OFFBOARD_PORT_BASE,
    with_instance,
)
from qfsitl.mavlink.px4_modes import AutoSubMode, MainMode, decode_custom_mode, mode_name
from qfsitl.mavlink.signing import SigningStreams
from qfsitl.mavlink.state_link import (
    MOCAP,
    MSG_HIL_STATE,
    MSG_ODOMETRY,
    PERIOD_ESTIMATE,
    PERIOD_FRAMES,
    PERIOD_TRUTH,
    ActuatorEncoder,
    AttitudeTargetEncoder,
    Odometry,
    odometry_of,
    odometry_of_values,
)
from qfsitl.mission import Mission
from qfsitl.runtime import phases, run_log
from qfsitl.runtime import telemetry as app_telemetry
from qfsitl.runtime.collector import hold_collector
from qfsitl.runtime.exit_codes import (
    EXIT_CHECK_FAILED,
    EXIT_INTERRUPTED,
    EXIT_MODE_LOST,
    EXIT_OK,
    EXIT_VEHICLE_LOST,
)
from qfsitl.runtime.output import report_log
from qfsitl.runtime.plot_workers import PlotWorkers
from qfsitl.runtime.progress import Progress
from qfsitl.runtime.run_log import RunLog
from sim_vehicle.period_trace import tracer

SPIN_S = 300e-6
_stamp = tracer("offboard")  # the lockstep's period (sim_vehicle.period_trace), opt-in
#: ``OffboardApp._fly``'s verdicts on a period's estimate: answered already, withheld (its
#: truth before it is missing), past the mission's end, or to be answered now
_OLD, _WITHHELD, _END, _ANSWER = range(4)
SIGNING_LINK_ID = 0  # the offboard's one link



@dataclass
class _Ending:
    """How a stream of batches ended (``OffboardApp._batches``): an exit status."""

    status: int = EXIT_INTERRUPTED


@dataclass
class OffboardOptions:
    """Everything ``qfsitl offboard`` can be told. Ports before adding the instance."""

    mission: Mission
    out_dir: Path
    instance: int = 0
    listen_port: int = OFFBOARD_PORT_BASE
    vehicle_port: int = VEHICLE_OFFBOARD_PORT_BASE
    output: str = "actuators"  # or "attitude"
    check: bool = False
    connect_timeout_s: float = 30.0  # wall time to find the vehicle
    lost_timeout_s: float = 5.0  # wall time without state before the vehicle counts as lost
    stream_before_mode_s: float = 1.2  # simulated time of setpoint streaming before OFFBOARD
    progress: bool = True
    target_system: int | None = None  # the vehicle's system id; None: the first one heard
    signing_key: bytes | None = None  # MAVLink 2 signing (None: off)
    lockstep: bool = False  # the vehicle runs in lockstep (and resends late states)
    #: an estimate in -> the answer out in one compiled call (``compiled_period``; False: the
    #: Python path, the same flight)
    compiled_period: bool = True
    log_format: str = "csv"  # the timeseries file, streamed: "csv" or "parquet"
    plots: bool = True  # the PNG plots beside it (``--no-plots``: none)
    link_impairment: ImpairmentConfig = field(default_factory=ImpairmentConfig)  # egress

    @property
    def listen_port_n(self) -> int:
        """The port the offboard listens on: ``listen_port`` + the instance."""
        return with_instance(self.listen_port, self.instance)

    @property
    def vehicle_port_n(self) -> int:
        """The vehicle's port the offboard sends to: ``vehicle_port`` + the instance."""
        return with_instance(self.vehicle_port, self.instance)


class OffboardApp:
    """Connect, arm, fly, report. ``run()`` returns the exit status."""

    def __init__(self, opts: OffboardOptions, telemetry: Any = None,
                 plot_workers: PlotWorkers | None = None) -> None:
        self.opts = opts
        self.plot_workers = plot_workers  # forked before the flight (else plots forked after)
        self.telemetry = telemetry if telemetry is not None else app_telemetry.disabled("offboard")
        m = opts.mission
        self.params = setup.vehicle_params(m)
        self.side = setup.build_control_side(m, self.params)
        setup.warm_up(self.side)  # while the vehicle starts, not in its first period
        run_log.warm_up()  # nor at the first flush of the log (real time cannot wait)
        phases.mark("offboard", "kernels")
        est = self.side.controller.estimates
        # the truth's HIL_STATE_QUATERNION is never read here: not unpacked
        self.codec = MavCodec(DEFAULT_SYSID, OFFBOARD_COMPID, lazy_ids=frozenset({MSG_HIL_STATE}))
        if opts.signing_key is not None:
            self.codec.enable_signing(opts.signing_key, SIGNING_LINK_ID, SigningStreams())
        self.actuators = ActuatorEncoder(self.codec.mav, est.omega_max_rad_s)
        self.attitude = AttitudeTargetEncoder(self.codec.mav, est.u1_max_n)
        self.target_system = opts.target_system  # learnt in _connect when not given
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind((LOOPBACK, opts.listen_port_n))
        # the same socket, never waiting: the busy-poll reads with it (one system call a try,
        # where a select and the timed socket's poll before its read are three)
        self._sock_now = self.sock.dup()
        self._sock_now.setblocking(False)
        self.vehicle_addr = (LOOPBACK, opts.vehicle_port_n)
        self._sendto, self.egress = ImpairedSender.for_socket(self.sock, opts.link_impairment,
                                                              "offboard")
        if self.egress is not None:  # impaired: every wait also sends what is due
            self._recv = self._recv_impaired  # type: ignore[method-assign]  # chosen once per run
        #: the mission's periods compiled (``compiled_period``), for rotor commands
        self.compiled: CompiledEstimate | None = None
        if (opts.output != "attitude" and opts.compiled_period and self.egress is None
                and CompiledEstimate.usable_for(self.side.controller)):
            self.compiled = CompiledEstimate(self.side, self.codec, est.omega_max_rad_s,
                                             self._sendto, self.vehicle_addr)
        self.withheld_answers = 0  # lockstep: answers held back until a truth came
        self.repeated_answers = 0  # estimates answered again (the vehicle's resends)
        self.log = RunLog(opts.out_dir, opts.log_format)  # streamed as the flight goes
        self.acks: dict[int, int] = {}
        self.statustexts: list[str] = []
        self.heard_other: set[int] = set()  # systems heard that are not the target
        self.vehicle_mode = ""  # the mode of the vehicle's last heartbeat (PX4 name)
        self.vehicle_flying_offboard = False  # the last heartbeat said: armed in OFFBOARD
        self.foreign_datagrams = 0  # datagrams not from the vehicle's port, dropped
        self.unusable_states = 0  # ODOMETRY with NaN/inf or no unit quaternion, dropped
        self._stop = False
        self._timeout_s: float | None = None
        self.wall_fly_s = 0.0
        # before the mission: is the vehicle at its start pose, else fly it there (approach.py)
        self.approach_controller = FlatnessController(approach_config(self.side.config), est)
        self.settle = SettleRule()
        self.at_start = False  # decided when the arm command goes out
        self.approach: dict[str, Any] = {}  # metrics.json's "approach"
        self.flight_end_s: float | None = None  # time.monotonic() at the flight's end

    # --- plumbing ------------------------------------------------------------------------

    def set_stop(self, *_args: Any) -> None:
        """Ask the loop to end (signal handler)."""
        self._stop = True

    def _send(self, msg: Any) -> None:
        self._sendto(self.codec.pack(msg), self.vehicle_addr)

    def _command(self, command: int, *params: float) -> None:
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        self._send(mavlink.MAVLink_command_long_message(self.target_system or 0,
                                                        DEFAULT_COMPID, command, 0, *p))

    def _set_mode(self, main: int, sub: int = 0) -> None:
        self._command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                      float(main), float(sub))

    def _recv(self, timeout_s: float) -> list[Any]:
        """The messages of the next datagram, or [] if none arrives within ``timeout_s``."""
        sock = self.sock
        now = self._sock_now
        end = 0.0  # busy-poll a moment (see sim_vehicle.lockstep): SPIN_S from the first miss
        while True:
            try:
                data, addr = now.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                t = time.perf_counter()
                if not end:
                    end = t + SPIN_S
                if t < end:
                    continue
                break
            return self._accept(data, addr)
        if timeout_s != self._timeout_s:
            sock.settimeout(timeout_s)
            self._timeout_s = timeout_s
        try:
            data, addr = sock.recvfrom(65535)
        except (TimeoutError, InterruptedError, BlockingIOError):
            return []
        return self._accept(data, addr)

    def _recv_impaired(self, timeout_s: float) -> list[Any]:
        """``_recv``, waking when a delayed datagram is due; sends what is due."""
        egress = self.egress
        if egress is None:  # not impaired (then this is never installed as _recv)
            return OffboardApp._recv(self, timeout_s)
        next_due = egress.flush()
        msgs = OffboardApp._recv(self, max(min(timeout_s, next_due - time.monotonic()), 0.0))
        egress.flush()
        return msgs

    def _accept(self, data: bytes, addr: tuple[str, int]) -> list[Any]:
        """The messages of one datagram from the vehicle's port; anyone else's are dropped
        unread and counted (a forged state must not steer, or end, the flight)."""
        _stamp("R")
        if addr != self.vehicle_addr:
            self.foreign_datagrams += 1
            return []
        if self.compiled is not None:  # the mission's estimate, answered compiled
            answered = self.compiled.take(data)  # (its answer's send noted "E" there)
            if answered is not None:
                return answered
        codec = self.codec
        both = codec.decode_whole_frames(PERIOD_FRAMES, data, (PERIOD_ESTIMATE, PERIOD_TRUTH))
        if both is not None:  # the period's datagram: its ODOMETRYs read without a message
            src = data[SRC_SYSTEM_AT]  # object (HIL_STATE_QUATERNION unread)
            return [odometry_of_values(both[0], src), odometry_of_values(both[1], src)]
        values = codec.decode_whole(ODOMETRY, data)  # the estimate's datagram, or
        if values is not None:  # another lone ODOMETRY: read without a message object
            return [odometry_of_values(values, data[SRC_SYSTEM_AT])]
        return codec.decode(data)

    def take(self, data: bytes, addr: tuple[str, int], k: int) -> None:
        """One datagram as the flight takes it (the steps of ``_fly``): accept, classify,
        note, control period ``k`` on an estimate and answer it, decode a truth."""
        msgs = self._accept(data, addr)
        est, truths, other = self._classify(msgs)
        if other:
            self._note(msgs)
        if type(est) is Odometry:
            out, _, _ = self._control(k, est)
            self._answer(est.time_usec, out, armed=True)
        for truth in truths:
            quat_to_euler(truth.state.quat_wxyz)

    def _note(self, msgs: list[Any]) -> None:
        for m in msgs:
            if type(m) is Odometry:
                continue
            t = m.get_type()
            if t == "COMMAND_ACK":
                self.acks[m.command] = m.result
            elif t == "STATUSTEXT":
                self.statustexts.append(m.text)
            elif t == "HEARTBEAT" and m.get_srcComponent() == DEFAULT_COMPID:
                main, sub = decode_custom_mode(m.custom_mode)
                self.vehicle_mode = mode_name(main, sub)
                self.vehicle_flying_offboard = (
                    main == MainMode.OFFBOARD
                    and bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED))

    # --- state handling ------------------------------------------------------------------

    def _classify(self, msgs: list[Any]
                  ) -> tuple[Odometry | Answered | None, list[Odometry], bool]:
        """(the estimate or None, the truths in order, any message but state?), ODOMETRYs as
        ``Odometry``, an estimate the compiled period answered as it was read as its
        ``Answered``. A state with a NaN, an infinity or no unit quaternion is dropped and
        counted: it cannot be flown on, and it would poison the controller's integrators. A
        resend holds two truths (the period before and the estimate's)."""
        est: Odometry | Answered | None = None
        truths = []
        other = False
        for m in msgs:
            if type(m) is Answered:  # the estimate, answered compiled as it was read
                est = m
                continue
            if type(m) is not Odometry:  # a message object (the estimate comes read already)
                mid = m.get_msgId()
                if mid != MSG_ODOMETRY:
                    other = other or mid != MSG_HIL_STATE
                    continue
                m = odometry_of(m)
            if not m.usable:
                self.unusable_states += 1
            elif m.estimator_type == MOCAP:
                truths.append(m)
            else:
                est = m
        return est, truths, other

    def _estimate_in(self, msgs: list[Any]) -> Odometry:
        """The estimate of a batch that holds one (the phases hand such batches on)."""
        est = self._classify(msgs)[0]
        if type(est) is not Odometry:
            raise ValueError("no estimate in the batch")  # a phase handed on a wrong batch
        return est

    def _answer(self, t_us: int, out: ControlOutput, armed: bool) -> None:
        if self.opts.output == "attitude":
            buf = self.attitude.encode(t_us, out.target.q_ref_wxyz, out.target.position.u1_n)
        else:
            buf = self.actuators.encode(t_us, out.omega_cmd_rad_s, armed)
        self._sendto(buf, self.vehicle_addr)

    def _control(self, k: int, est: Odometry) -> tuple[ControlOutput, tuple, tuple]:
        s = est.state
        euler = quat_to_euler(s.quat_wxyz)
        if self.opts.output == "attitude":
            return setup.attitude_step(self.side, k, s.pos_m, s.vel_m_s, euler[2])
        return setup.control_step(self.side, k, s.pos_m, s.vel_m_s, euler, s.omega_body_rad_s)

    def _control_answered(self, k: int, est: Odometry) -> tuple[ControlOutput, tuple, tuple]:
        """``_control`` of an armed period, its answer sent the moment the command is known
        (the lockstep's critical path ends there; the output's objects are built after).
        Not for an estimate the compiled period answered (``CompiledEstimate.take``)."""
        if self.opts.output == "attitude":
            out, ref, ideal = self._control(k, est)
            self._answer(est.time_usec, out, armed=True)
            return out, ref, ideal
        s = est.state
        t_us, encode, sendto, addr = est.time_usec, self.actuators.encode, self._sendto, \
            self.vehicle_addr

        def answer(omega: Sequence[float]) -> None:
            sendto(encode(t_us, omega, True), addr)
            _stamp("E")

        return setup.control_step(self.side, k, s.pos_m, s.vel_m_s, quat_to_euler(s.quat_wxyz),
                                  s.omega_body_rad_s, answer)

    # --- phases --------------------------------------------------------------------------

    def _connect(self) -> bool:
        """Wait for the vehicle's heartbeat (or any of its messages): from system
        ``target_system``, or, when none was given, the first system heard, which becomes
        the target. The offboard then speaks as a component of that system (PX4's onboard
        computer convention)."""
        limit = time.monotonic() + self.opts.connect_timeout_s
        while not self._stop and time.monotonic() < limit:
            msgs = self._recv(0.2)
            for m in msgs:
                heard = m.get_srcSystem()
                if self.target_system is None:
                    self.target_system = heard
                if heard == self.target_system:
                    self.codec.set_sysid(heard)
                    self.attitude.set_target(heard)
                    self._note(msgs)
                    return True
                self.heard_other.add(heard)
        return False

    def _preflight(self) -> list[Any] | None:
        """Stream setpoints, switch to OFFBOARD, arm. Returns the messages holding the first
        armed state (the mission's t = 0), or None if the vehicle went quiet or we stopped.

        Armed is known from the ack or from a heartbeat armed in OFFBOARD; the first armed
        state is the first estimate newer than the one the arm command followed and than
        every estimate that came before armed was known (the vehicle leaves its start pose
        the period after it armed). The vehicle may take the command in a later period than
        the one it followed (it came after that period's answer, which had released the
        period): it then arms while it waits in that later period, after its estimate went
        out, so that estimate came before the ack; a copy of it that the vehicle resends
        after the ack is still a state before arming, not the mission's t = 0. An ack later
        than the one-second retry still starts the mission (the retry had begun). In lockstep
        the arm command goes out in place of the answer to its estimate, which waits for the
        outcome: the vehicle arms within that very period whatever is lost, and every copy of
        that estimate it sends while the outcome is unknown (the command or its ack was lost)
        brings the command again.

        Every estimate goes through the settle rule at the mission's start pose; the arm
        command waits until the rule says settled or not there, and ``at_start`` keeps which
        (``_to_start`` flies the approach when not)."""
        arm = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
        k0 = 0
        stream_t0_us: int | None = None
        mode_sent = arm_sent = False
        arm_t_us = -1  # the estimate the arm command followed
        unarmed_us = -1  # the newest estimate that came before armed was known
        last_rx = time.monotonic()
        resend = 0.0
        self.side.controller.reset()
        while not self._stop:
            msgs = self._recv(0.2)
            now = time.monotonic()
            if not msgs:
                if now - last_rx > self.opts.lost_timeout_s:
                    return None
                continue
            last_rx = now
            self._note(msgs)
            est = self._classify(msgs)[0]
            if type(est) is not Odometry:  # none (the compiled period answers none here)
                continue
            t_us = est.time_usec
            armed = self.acks.get(arm) == 0 or self.vehicle_flying_offboard
            if arm_t_us >= 0 and armed and t_us > max(arm_t_us, unarmed_us):
                return msgs  # (armed by an arm command sent before a retry began, too)
            if not armed:
                unarmed_us = max(unarmed_us, t_us)
            psi = self._observe_start(est)
            if self.opts.lockstep and arm_sent and t_us == arm_t_us and not (
                    armed or arm in self.acks):
                self._command(arm, 1.0)  # asked again: the command or its ack was lost
                continue
            if stream_t0_us is None:
                stream_t0_us = t_us
            streamed_s = (t_us - stream_t0_us) * 1e-6
            mode_ok = self.acks.get(mavlink.MAV_CMD_DO_SET_MODE) == 0
            # settled at the start pose or not there: known once the rule's clock is not
            # running (a vehicle held at its start waits the rule's 2 s before it is armed)
            known = self.settle.settled or not self.settle.within
            arm_now = mode_sent and mode_ok and not arm_sent and known
            if arm_now:
                self.at_start = at_start(self.settle, psi, self._start_pose()[1])
            if arm_now and self.opts.lockstep:  # in place of this answer
                self.acks.pop(arm, None)
                self._command(arm, 1.0)
                arm_sent, resend, arm_t_us = True, now + 1.0, t_us
                continue
            # a setpoint for every state: the stream the vehicle wants before OFFBOARD
            out, _, _ = self._control(k0, est)
            self.side.controller.reset()
            self._answer(t_us, out, armed=False)
            if not mode_sent and streamed_s >= self.opts.stream_before_mode_s:
                self.acks.pop(mavlink.MAV_CMD_DO_SET_MODE, None)
                self._set_mode(MainMode.OFFBOARD)
                mode_sent, resend = True, now + 1.0
            elif arm_now:
                self.acks.pop(arm, None)
                self._command(arm, 1.0)
                arm_sent, resend, arm_t_us = True, now + 1.0, t_us
            elif now > resend and (mode_sent or arm_sent):  # no (good) ack: try again
                mode_sent = arm_sent = False
                stream_t0_us = t_us - round(self.opts.stream_before_mode_s * 1e6)
        return None

    def _start_pose(self) -> tuple[tuple[float, float, float], float]:
        """The mission's start pose: the reference's first position and yaw."""
        pos, _, _, psi = self.side.rows[0]
        return pos, psi

    def _observe_start(self, est: Odometry) -> float:
        """Feed the estimate to the settle rule at the start pose; its yaw."""
        s = est.state
        self.settle.update(est.time_usec * 1e-6, s.pos_m, s.vel_m_s, self._start_pose()[0])
        return quat_to_euler(s.quat_wxyz)[2]

    def _say(self, t_s: float, text: str) -> None:
        """One console line (and telemetry event) per phase."""
        print(f"offboard: {text}", flush=True)
        self.telemetry.event(t_s, "info", text)

    def _to_start(self, first: list[Any]) -> tuple[list[Any] | None, int]:
        """At the start pose, or flown there (``_approach``): (the messages holding the
        estimate that is the mission's t = 0, EXIT_OK), or (None, why not)."""
        est = self._estimate_in(first)
        s = est.state
        t_s = est.time_usec * 1e-6
        psi = quat_to_euler(s.quat_wxyz)[2]
        start_m, start_psi = self._start_pose()
        if self.at_start:
            self.approach = approach_metrics(None, s.pos_m, psi, 0.0, s.pos_m, s.vel_m_s,
                                             start_m, self.settle)
            self._say(t_s, f"approach: none, the vehicle is at the start pose (settled "
                           f"{self.settle.describe()})")
            self._say(t_s, f"mission {self.opts.mission.name}: t = 0")
            return first, EXIT_OK
        plan = Approach.plan(t_s, s.pos_m, psi, start_m, start_psi)
        self._say(t_s, f"approach: {plan.describe()}")
        settled, status, t_end_s = self._approach(plan, first)
        if settled is not None:
            s0 = self._estimate_in(settled).state
            self.approach = approach_metrics(plan, s.pos_m, psi, t_end_s - t_s, s0.pos_m,
                                             s0.vel_m_s, start_m, self.settle)
            self._say(t_end_s, f"settled at the start pose {t_end_s - t_s:.2f} s after the "
                               f"approach began ({self.settle.describe()}; off by "
                               f"{self.settle.error_m:.3f} m at {self.settle.speed_m_s:.3f} m/s)")
            self._say(t_end_s, f"mission {self.opts.mission.name}: t = 0")
        elif status == EXIT_INTERRUPTED:
            print("offboard: interrupted during the approach: the vehicle is told to land; "
                  "no mission flown", flush=True)
        return settled, status

    def _approach(self, plan: Approach, first: list[Any]
                  ) -> tuple[list[Any] | None, int, float]:
        """Fly ``plan`` with the approach's loop, one answer per estimate, until the settle
        rule holds at the start pose once the reference has arrived: (the messages holding
        that estimate, unanswered: the mission's t = 0; EXIT_OK; its time), or (None, why
        not, the last estimate's time). A copy of the estimate answered last is answered
        again (a lockstep resend); a vehicle that leaves OFFBOARD ends it (EXIT_MODE_LOST)."""
        ctrl = self.approach_controller
        ctrl.reset()
        self.settle.reset()
        self.vehicle_flying_offboard = True  # armed in OFFBOARD (acked)
        t_done_us = -1
        last_out: ControlOutput | None = None
        t_s = plan.t0_s
        ending = _Ending()
        for got, est, _ in self._batches(first, ending):
            if est is None:
                continue
            t_us = est.time_usec
            if t_us <= t_done_us:  # answered already: a resend, or a late copy
                if t_us == t_done_us and last_out is not None:
                    self._answer(t_us, last_out, armed=True)
                    self.repeated_answers += 1
                continue
            t_s = t_us * 1e-6
            s = est.state
            if plan.settled(self.settle, t_s, s.pos_m, s.vel_m_s):
                return got, EXIT_OK, t_s
            if plan.timed_out(t_s):
                print(f"error: not settled at the start pose {t_s - plan.t0_s:.1f} s after the "
                      f"approach began ({self.settle.describe()}; off by "
                      f"{self.settle.error_m:.3f} m at {self.settle.speed_m_s:.3f} m/s)",
                      flush=True)
                return None, EXIT_VEHICLE_LOST, t_s
            out = self._control_on(ctrl, plan.reference(t_s), s)
            self._answer(t_us, out, armed=True)
            t_done_us, last_out = t_us, out
        if ending.status == EXIT_VEHICLE_LOST:
            print(f"error: vehicle lost during the approach (no state for "
                  f"{self.opts.lost_timeout_s:g} s)", flush=True)
        elif ending.status == EXIT_MODE_LOST:
            print(f"warning: offboard control lost during the approach: the vehicle "
                  f"is in {self.vehicle_mode or 'another mode'}", flush=True)
        return None, ending.status, t_s

    def _batches(self, first: list[Any] | None, ending: _Ending
                 ) -> Iterator[tuple[list[Any], Any, list[Any]]]:
        """The messages as they come, from ``first``, classified: (the batch, its estimate
        or None, its truths). Ends on a stop (``ending.status`` EXIT_INTERRUPTED), after
        ``lost_timeout_s`` of silence (EXIT_VEHICLE_LOST), or when a ground station or a
        failsafe took the vehicle out of OFFBOARD (EXIT_MODE_LOST)."""
        last_rx = time.monotonic()
        msgs = first
        while not self._stop:
            if msgs is None:
                msgs = self._recv(0.25)
            if not msgs:
                msgs = None
                if time.monotonic() - last_rx > self.opts.lost_timeout_s:
                    ending.status = EXIT_VEHICLE_LOST
                    return
                continue
            last_rx = time.monotonic()
            got, msgs = msgs, None
            est, truths, other = self._classify(got)
            if other:
                self._note(got)
                if not self.vehicle_flying_offboard:
                    ending.status = EXIT_MODE_LOST
                    return
            yield got, est, truths

    def _control_on(self, ctrl: FlatnessController, ref: tuple, s: Any) -> ControlOutput:
        """One period of ``ctrl`` on the reference row ``ref`` (pos, vel, acc, ψ) and the
        state ``s`` (an ``Odometry``'s), in the output this offboard sends."""
        pos, vel, acc, psi = ref
        euler = quat_to_euler(s.quat_wxyz)
        if self.opts.output == "attitude":
            return setup.attitude_output(ctrl.attitude_target(pos, vel, acc, psi, s.pos_m,
                                                              s.vel_m_s, euler[2]))
        return ctrl.update(pos, vel, acc, psi, s.pos_m, s.vel_m_s, euler, s.omega_body_rad_s)

    def _log(self, period: Answered, truth: Odometry) -> None:
        """The row of ``period`` with its truth."""
        self.log.append_row(period.row(period.k * self.side.dt_s, truth.state))

    def _fly(self, first: list[Any]) -> int:
        """The mission, one answer per estimate, from the one in ``first``.

        The answer goes out as soon as the estimate is in (the lockstep's critical path);
        logging, telemetry and the truth (behind the estimate in its datagram) are handled
        while the vehicle computes.
        An estimate answered already is answered again (the same command) if it is the last
        one answered, else ignored; in lockstep one is withheld while the truth of the
        period before is missing (the vehicle's resend brings it). A truth is logged when it
        is the pending period's, kept when it came before its estimate.
        """
        side = self.side
        n = side.n_steps
        dt = side.dt_s
        per_s = side.periods_per_s
        bar = Progress(self.opts.mission.duration_s, f"offboard {self.opts.mission.name}",
                       enabled=self.opts.progress)
        publish = self.telemetry.publish
        wants = getattr(self.telemetry, "wants", None)  # None: every sample built
        lockstep = self.opts.lockstep
        side.controller.reset()
        t0_us = self._estimate_in(first).time_usec
        # the mission's t = 0 on the vehicle's clock: recordings are aligned on this event
        self.telemetry.event(t0_us * 1e-6, "mission_start", self.opts.mission.name)
        pending: Answered | None = None  # the period waiting for its truth
        early: Any = None  # the last truth that came before its estimate
        last: Answered | None = None  # the period answered last, k_done
        self.vehicle_flying_offboard = True  # armed in OFFBOARD (acked); heartbeats may say not
        k_done = -1

        def verdict(k: int) -> int:
            """What period k's estimate gets now (the rules of the docstring, read when it
            comes): ``_OLD`` answered already, ``_WITHHELD``, ``_END`` past the mission, or
            ``_ANSWER``."""
            if k <= k_done:
                return _OLD
            if lockstep and pending is not None and k == k_done + 1:
                return _WITHHELD
            return _END if k >= n else _ANSWER

        compiled = self.compiled
        if compiled is not None:
            compiled.start(t0_us, lambda k: verdict(k) == _ANSWER)
        gc.freeze()  # what exists now (numba, scipy, zenoh…) leaves the collector's scans
        wall0 = time.perf_counter()
        ending = _Ending(EXIT_OK)  # the mission flown to its end, unless the batches end
        for _, est, truths in self._batches(first, ending):
            for truth in truths:  # a resend holds the truth before the estimate's
                if pending is not None and truth.time_usec == pending.time_usec:
                    self._log(pending, truth)
                    pending = None
                else:
                    early = truth
            if est is None:
                continue
            t_us = est.time_usec
            if type(est) is Answered:  # answered compiled as it was read: verdict _ANSWER
                period = est
                k = period.k
            else:
                k = side.period_of(t_us, t0_us)
                v = verdict(k)
                if v == _OLD:  # answered already: asked again (a resend), or a late copy
                    if k == k_done and last is not None:
                        self._answer(t_us, last.out(), armed=True)
                        self.repeated_answers += 1
                    continue
                if v == _WITHHELD:  # until the truth of k_done comes (a resend)
                    self.withheld_answers += 1
                    continue
                if v == _END:
                    break
                out, ref, ideal = self._control_answered(k, est)  # critical path ends in it
                period = Answered(t_us, k, None, ref, ideal, out)
            k_done, last = k, period
            pending = period
            if early is not None and early.time_usec == t_us:
                self._log(period, early)
                pending = None
            t = t_us * 1e-6  # telemetry carries the vehicle's clock
            side.publish(publish, t, k, period.ideal, period.out, wants)
            if k % per_s == 0:  # once a simulated second: progress, link
                bar.update(k * dt)
                self.telemetry.publish_status(t, counters={"periods": k + 1},
                                              link={"mavlink": dict(self.codec.counters)})
        if compiled is not None:
            compiled.stop()
        status = ending.status
        self.wall_fly_s = time.perf_counter() - wall0
        self.flight_end_s = time.monotonic()
        bar.close()
        t_end = t0_us * 1e-6 + max(k_done, 0) * dt
        if status == EXIT_MODE_LOST:
            text = (f"offboard control lost at t = {max(k_done, 0) * dt:.2f} s: the vehicle is "
                    f"in {self.vehicle_mode or 'another mode'}, not armed in OFFBOARD; "
                    "not commanding it any more")
            print(f"warning: {text}", flush=True)
            self.telemetry.event(t_end, "warning", text)
        done = "complete" if status == EXIT_OK and not self._stop else "aborted"
        self.telemetry.event(t_end, "mission_end", done)
        return EXIT_INTERRUPTED if self._stop else status

    def _leave_safe(self, land: bool) -> None:
        """Hand the vehicle to its flight stack: hold at the end, land when interrupted."""
        sub = AutoSubMode.LAND if land else AutoSubMode.LOITER
        for _ in range(3):
            self.acks.pop(mavlink.MAV_CMD_DO_SET_MODE, None)
            self._set_mode(MainMode.AUTO, sub)
            limit = time.monotonic() + 0.3
            while time.monotonic() < limit:
                self._note(self._recv(0.05))
                if mavlink.MAV_CMD_DO_SET_MODE in self.acks:
                    return

    # --- main ----------------------------------------------------------------------------

    def run(self) -> int:
        """Connect, fly, write results; the exit status."""
        mission = self.opts.mission
        if not self._connect():
            which = "" if self.opts.target_system is None else \
                f" with system id {self.opts.target_system}"
            other = "" if not self.heard_other else \
                f" (heard system {', '.join(map(str, sorted(self.heard_other)))})"
            print(f"error: no vehicle{which} heard on udp {LOOPBACK}:"
                  f"{self.sock.getsockname()[1]} within {self.opts.connect_timeout_s:g} s"
                  f"{other}")
            return EXIT_VEHICLE_LOST
        phases.mark("offboard", "heartbeats")
        first = self._preflight()
        phases.mark("offboard", "setpoints")
        if first is None:
            print("error: the vehicle went quiet before it was armed"
                  + ("" if not self.statustexts else f" (last: {self.statustexts[-1]})"))
            return EXIT_INTERRUPTED if self._stop else EXIT_VEHICLE_LOST
        first, status = self._to_start(first)
        if first is None:  # not at the start pose: no mission flown, no files
            if status != EXIT_MODE_LOST:
                self._leave_safe(land=True)
            return status
        hold_collector()  # what start-up loaded and built: no period of the flight walks it
        status = self._fly(first)
        phases.mark("offboard", "flight")
        if status != EXIT_MODE_LOST:  # else whoever took the vehicle over keeps it
            self._leave_safe(land=status != EXIT_OK)
        phases.mark("offboard", "handover")
        extra = {
            "mission": mission.name, "seed": mission.seed, "mode": f"offboard-{self.opts.output}",
            "complete": status == EXIT_OK, "codec": dict(self.codec.counters),
            "foreign_datagrams": self.foreign_datagrams,
            "unusable_states": self.unusable_states, "approach": self.approach,
            **self._link_counters()}
        failures = report_log(mission, self.log, self.opts.out_dir, wall_time_s=self.wall_fly_s,
                              extra=extra, flight_end_s=self.flight_end_s,
                              workers=self.plot_workers, plots=self.opts.plots)
        phases.mark("offboard", "files")
        if failures is None:
            print("error: no state received in flight")
            return status if status != EXIT_OK else EXIT_VEHICLE_LOST
        if status == EXIT_VEHICLE_LOST:
            print("error: vehicle lost (no state for "
                  f"{self.opts.lost_timeout_s:g} s); results are partial")
        if status == EXIT_OK and self.opts.check and failures:
            return EXIT_CHECK_FAILED
        return status

    def _link_counters(self) -> dict[str, Any]:
        """What lossy links cost: answers withheld and repeated, what the impairment did;
        and how many answers the compiled period gave (``compiled_period``)."""
        out: dict[str, Any] = {"withheld_answers": self.withheld_answers,
                               "repeated_answers": self.repeated_answers,
                               "compiled_answers": 0 if self.compiled is None
                               else self.compiled.taken}
        if self.egress is not None:
            out["impairment"] = self.egress.counters()
        return out

    def close(self) -> None:
        """Release the socket (and plot workers never handed the plots: they exit)."""
        if self.plot_workers is not None:
            self.plot_workers.close()
        self._sock_now.close()
        self.sock.close()


def install_signal_handlers(app: Any) -> None:
    """SIGINT and SIGTERM end the flight cleanly (vehicle told to land, files written);
    ``app`` has ``set_stop``."""
    signal.signal(signal.SIGINT, app.set_stop)
    signal.signal(signal.SIGTERM, app.set_stop)

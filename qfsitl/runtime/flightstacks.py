"""Real flight stacks (PX4 SITL, ArduCopter SITL) started beside the bridged vehicle.

The stacks are the user's own builds (see docs/flight-stacks.md): PX4 at ``--px4-dir`` /
``$QFSITL_PX4_DIR`` (a ``px4_sitl_default`` build's ``bin/`` and ``etc/``), ArduCopter at
``--ardupilot-bin`` / ``$QFSITL_ARDUPILOT_BIN``, both defaulting to
``$QFSITL_FLIGHTSTACKS`` (``/opt/flightstacks``) ``/px4`` and ``/ardupilot/arducopter``.

Both stacks bind every network interface, so they only ever run inside a **loopback-only
network namespace** (``unshare -n``, or ``unshare -rn`` without root), together with
everything that talks to them: ``reexec_in_netns`` re-executes the calling command inside
one, ``in_loopback_netns`` tells whether we are there. Nothing here builds a stack.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

from qfsitl.mavlink.frames import DEFAULT_HOME
from qfsitl.mavlink.ports import LOOPBACK
from sim_vehicle.bridge.paramfiles import (
    ARDUPILOT_PARM_FILE,
    PX4_PARAMS_FILE,
    param_text,
    read_param_file,
)
from sim_vehicle.bridge.rates import (
    ARDUPILOT_EXTNAV_PARAMS,
    ARDUPILOT_SITL_GYRO_RATES_HZ,
    StackRates,
    ardupilot_frame_rate_hz,
)

DEFAULT_ROOT = Path("/opt/flightstacks")
NETNS_ENV = "QFSITL_IN_NETNS"


def stacks_root() -> Path:
    """``$QFSITL_FLIGHTSTACKS`` or ``/opt/flightstacks``."""
    return Path(os.environ.get("QFSITL_FLIGHTSTACKS", DEFAULT_ROOT))


def px4_dir(given: str | None = None) -> Path:
    """The PX4 build: ``given``, ``$QFSITL_PX4_DIR`` or ``<stacks root>/px4``."""
    return Path(given or os.environ.get("QFSITL_PX4_DIR") or stacks_root() / "px4")


def ardupilot_bin(given: str | None = None) -> Path:
    """The ArduCopter SITL binary: ``given``, ``$QFSITL_ARDUPILOT_BIN`` or
    ``<stacks root>/ardupilot/arducopter``."""
    return Path(given or os.environ.get("QFSITL_ARDUPILOT_BIN")
                or stacks_root() / "ardupilot" / "arducopter")


def missing(stack: str, px4: str | None = None, ardupilot: str | None = None) -> str | None:
    """Why ``stack`` ("px4" or "ardupilot") cannot be started here, or None if it can."""
    if stack == "px4":
        d = px4_dir(px4)
        for need in (d / "bin" / "px4", d / "etc" / "init.d-posix" / "rcS"):
            if not need.exists():
                return (f"no PX4 SITL build: {need} not found (build PX4 yourself, see "
                        "docs/flight-stacks.md)")
        return None
    b = ardupilot_bin(ardupilot)
    if not (b.is_file() and os.access(b, os.X_OK)):
        return (f"no ArduCopter SITL binary: {b} not found (build it yourself, see "
                "docs/flight-stacks.md)")
    return None


def in_loopback_netns() -> bool:
    """True inside a network namespace whose only interface is the loopback.

    Reads ``/proc/self/net/dev`` (per network namespace); ``/sys/class/net`` shows the
    namespace that mounted sysfs, i.e. the host's interfaces even inside ``unshare -n``."""
    try:
        lines = Path("/proc/self/net/dev").read_text().splitlines()[2:]
    except OSError:
        return False
    return [ln.split(":", 1)[0].strip() for ln in lines] == ["lo"]


def netns_prefix() -> list[str] | None:
    """The command prefix that runs a command in a new loopback-only network namespace
    (loopback up), or None if this machine allows none."""
    unshare = shutil.which("unshare")
    ip = shutil.which("ip")
    if unshare is None or ip is None:
        return None
    for flags in (["-n"], ["-rn"]):
        probe = subprocess.run([unshare, *flags, "true"], capture_output=True, check=False)
        if probe.returncode == 0:
            script = f'{ip} link set lo up && exec "$@"'
            return [unshare, *flags, "--", "sh", "-c", script, "sh"]
    return None


def reexec_in_netns(argv: list[str]) -> None:
    """Replace this process by ``argv`` inside a new loopback-only namespace (never returns);
    raises ``RuntimeError`` if no namespace can be made."""
    prefix = netns_prefix()
    if prefix is None:
        raise RuntimeError("cannot create a loopback-only network namespace (needs root or "
                           "unprivileged user namespaces, 'unshare' and 'ip'); the flight "
                           "stacks bind every interface, so they are not started without one")
    env = dict(os.environ, **{NETNS_ENV: "1"})
    os.execvpe(prefix[0], [*prefix, *argv], env)


#: ArduCopter's ``--speedup`` when no cap is asked for: its SITL sleeps only to hold the
#: simulated time to speed-up × wall time (SIM_Aircraft ``sync_frame_time``), so a speed-up
#: no run on this kind of machine reaches means "as fast as stack and bridge go" (the stack
#: alone on the bridge: 5.8-6x on 2 cores, docs/benchmarks.md)
ARDUPILOT_UNCAPPED_SPEEDUP = 100.0
#: PX4_SIM_SPEED_FACTOR when the lockstep is not capped. PX4's link-loss timeouts
#: (COM_OF_LOSS_T, COM_DL_LOSS_T, ...: rcS multiplies them by the factor) run on its lockstep
#: clock, while the companion on the other end of the link lives on the wall clock: at 10x
#: a 0.1 s stall of the companion on a loaded machine would be PX4's whole 1 s offboard-loss
#: timeout. The factor scales them to the speed the uncapped lockstep reaches (PX4 alone on
#: the bridge: 11-11.7x), so they mean in wall time what they mean in a real-time run.
PX4_UNCAPPED_SPEED_FACTOR = 10.0


def ardupilot_speedup(cap: float | None) -> float:
    """ArduCopter's ``--speedup`` for a speed cap (None: as fast as it goes)."""
    return ARDUPILOT_UNCAPPED_SPEEDUP if cap is None else cap


def px4_speed_factor(cap: float | None) -> float:
    """PX4_SIM_SPEED_FACTOR for a speed cap of the lockstep (None: uncapped)."""
    return PX4_UNCAPPED_SPEED_FACTOR if cap is None else cap


@dataclass
class StackCommand:
    """How to start a stack: argv, environment additions, working directory, log file."""

    argv: list[str]
    env: dict[str, str] = field(default_factory=dict)
    cwd: Path = Path(".")
    log: Path = Path("stack.log")

    def start(self) -> subprocess.Popen:
        """Start it (output to ``log``), in its own process group."""
        self.cwd.mkdir(parents=True, exist_ok=True)
        with open(self.log, "wb") as out:  # the child keeps its own copy
            return subprocess.Popen(self.argv, cwd=self.cwd, env={**os.environ, **self.env},
                                    stdout=out, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, start_new_session=True)


#: Topics PX4's logger writes beside its profile's (``SDLOG_PROFILE``), name → interval
#: [ms] (0: every message): the logger reads ``etc/logging/logger_topics.txt`` under its
#: storage dir, the working directory in SITL (logged_topics.cpp,
#: ``LoggedTopics::add_topics_from_file``; a topic already in the profile takes the file's
#: interval). ``vehicle_attitude_setpoint``, the companion's SET_ATTITUDE_TARGET as the
#: MAVLink receiver published it (the profile logs it every 50 ms), ``actuator_motors`` (every
#: 100 ms) and ``vehicle_attitude`` (the default profile logs it at every message in SITL
#: only), each at every message: when the stack took each setpoint, when its rate
#: controller answered it, and EKF2's lag behind its IMU (``qfsitl.compose.px4_cascade``).
PX4_LOGGED_TOPICS: dict[str, int] = {"vehicle_attitude_setpoint": 0, "actuator_motors": 0,
                                     "vehicle_attitude": 0}


def px4_rootfs_etc(workdir: Path, etc: Path) -> Path:
    """``workdir/etc`` as a directory of links to the build's ``etc`` entries plus
    ``logging/logger_topics.txt`` (``PX4_LOGGED_TOPICS``). PX4 links its working
    directory's ``etc`` to the build's only where no directory is there
    (``create_symlinks_if_needed``, posix main.cpp), so the build stays untouched."""
    here = workdir / "etc"
    if here.is_symlink() or here.is_file():
        here.unlink()
    elif here.is_dir():
        shutil.rmtree(here)
    (here / "logging").mkdir(parents=True)
    for entry in etc.iterdir() if etc.is_dir() else ():
        if entry.name != "logging":
            (here / entry.name).symlink_to(entry.resolve())
    (here / "logging" / "logger_topics.txt").write_text(
        "".join(f"{name} {interval_ms}\n" for name, interval_ms in PX4_LOGGED_TOPICS.items()))
    return here


def px4_command(workdir: Path, instance: int, params: dict[str, str], *, model: str = "none_iris",
                speed: float = 1.0, px4: str | None = None) -> StackCommand:
    """PX4 SITL with airframe ``model`` (an external simulator's: ``none_iris``), parameters
    set at boot (``PX4_PARAM_<NAME>``), its state in ``workdir`` (wiped first, its ULogs
    too: the one there after the flight is this flight's)."""
    d = px4_dir(px4)
    for stale in ("parameters.bson", "parameters_backup.bson", "dataman", "eeprom", "log"):
        target = workdir / stale
        if target.is_dir():
            shutil.rmtree(target, ignore_errors=True)
        elif target.exists():
            target.unlink()
    px4_rootfs_etc(workdir, d / "etc")
    env = {"PX4_SIM_MODEL": model, "PX4_SIM_SPEED_FACTOR": f"{speed:g}"}
    env.update({f"PX4_PARAM_{k}": v for k, v in params.items()})
    argv = [str(d / "bin" / "px4"), "-i", str(instance), "-d", "-s", "etc/init.d-posix/rcS",
            "-w", str(workdir), str(d / "etc")]
    return StackCommand(argv, env, workdir, workdir / "px4.log")


#: ArduCopter's home: PX4's default latitude/longitude, at **sea level**. ArduCopter scales
#: its thrust output by 1/air-density-ratio (AP_Motors_Thrust_Linearization.cpp,
#: get_compensation_gain; the ratio from the standard atmosphere at the baro's AMSL altitude,
#: AP_Baro_atmosphere.cpp), while the paper's vehicle model has no air density: at its own
#: default home (584 m) that is 5.8 % more thrust than commanded, a 0.18 m altitude offset
#: under the paper's PD. At 0 m AMSL the ratio is 1.
ARDUPILOT_HOME = f"{DEFAULT_HOME.lat_deg},{DEFAULT_HOME.lon_deg},0,0"


#: ArduCopter's physics frame rate on the bridge (``--rate``: SIM_RATE_HZ, SITL_cmdline.cpp;
#: the rate of its servo packets, each answered with one JSON state): twice its main loop's
#: rate (SCHED_LOOP_RATE, 400 Hz by default; ``rates.ardupilot_frame_rate_hz``, which
#: ``ardupilot_rates_file`` follows for another loop rate). SITL's default, 1200 Hz, is
#: three packets per loop: in lockstep the stack and the bridge take turns per packet, and
#: their CPU per packet, not the flight, set the pace (measured on 2 cores: 0.08-0.09 CPU s
#: each per simulated second at 1200 Hz, a 5.8x ceiling; bench/bridge.py). 800 is the lowest
#: that arms: SITL's IMU makes one sample per frame, and ArduCopter refuses to arm below 1.8
#: samples per loop (``AP_InertialSensor::pre_arm_check_gyro_backend_rate_hz``: at 400 Hz
#: "PreArm: Gyro 0 rate 400Hz < loop rate*1.8 720Hz"); its period, 1250 µs (1000 µs in the
#: ``paper`` profile), is whole µs, which SITL's clock keeps exactly
#: (``sim_vehicle.bridge.ardupilot_json.TIMESTAMP_SCALE``).
ARDUPILOT_FRAME_RATE_HZ = ardupilot_frame_rate_hz()


def ardupilot_command(workdir: Path, instance: int, defaults: list[Path], *, speedup: float = 1.0,
                      ardupilot: str | None = None, home: str = ARDUPILOT_HOME,
                      frame_rate_hz: int = ARDUPILOT_FRAME_RATE_HZ) -> StackCommand:
    """ArduCopter SITL on the JSON physics backend, parameters from ``defaults`` (in order,
    later files win), fresh EEPROM in ``workdir``, ``home`` "LAT,LON,ALT,HEADING",
    ``frame_rate_hz`` physics frames per simulated second."""
    argv = [str(ardupilot_bin(ardupilot)), "-w", "--model", f"JSON:{LOOPBACK}",
            "--speedup", f"{speedup:g}", "--rate", str(frame_rate_hz),
            "--instance", str(instance), "--home", home,
            "--defaults", ",".join(str(p.resolve()) for p in defaults)]
    return StackCommand(argv, {}, workdir, workdir / "arducopter.log")


def ardupilot_sysid_file(workdir: Path, sysid: int) -> Path:
    """A defaults file setting ArduCopter's system id, in ``workdir``: ``MAV_SYSID`` in the
    ArduCopter we build (GCS.cpp, ``AP_GROUPINFO("_SYSID"...)`` of the ``MAV`` group; the
    ``SYSID_THISMAV`` of older releases is gone, ArduCopter/Parameters.cpp)."""
    path = workdir / "sysid.parm"
    path.write_text(f"MAV_SYSID {sysid}\n")
    return path


def ardupilot_rates_file(workdir: Path, rates: StackRates) -> Path:
    """A defaults file setting ArduCopter's main loop to ``rates`` (``SCHED_LOOP_RATE``) and
    SITL's IMUs to those whose gyro keeps up with it (``SIM_IMU_COUNT``), in ``workdir``,
    and, where ``rates`` has the bridge's external navigation, EKF3 on it
    (``ARDUPILOT_EXTNAV_PARAMS``); start it with
    ``frame_rate_hz=rates.ardupilot_frame_rate_hz``. An IMU left out has no
    accelerometer calibration: ``copter.parm`` gives the second one offsets and scales, and
    ArduCopter refuses to arm when an absent accelerometer has them
    (``AP_InertialSensor::accel_calibrated_ok_all``: "3D Accel calibration needed")."""
    n = rates.ardupilot_imu_count
    lines = [f"SCHED_LOOP_RATE {param_text(rates.ardupilot_loop_rate_hz)}",
             f"SIM_IMU_COUNT {n}"]
    for imu in range(n + 1, len(ARDUPILOT_SITL_GYRO_RATES_HZ) + 1):
        lines += [f"INS_ACC{imu}{what}_{axis} 0" for what in ("OFFS", "SCAL")
                  for axis in "XYZ"]
    if rates.ardupilot_extnav_rate_hz is not None:
        lines += [f"{k} {param_text(v)}" for k, v in ARDUPILOT_EXTNAV_PARAMS.items()]
    path = workdir / "loop_rate.parm"
    path.write_text("\n".join(lines) + "\n")
    return path


def px4_rates_params(rates: StackRates) -> dict[str, str]:
    """PX4 parameters that follow the bridge's IMU rate (``sim_vehicle.bridge.rates.
    px4_rate_params``: ``EKF2_PREDICT_US`` one sample; ``IMU_INTEG_RATE`` and
    ``IMU_GYRO_RATEMAX`` the rate, so PX4 answers every HIL_SENSOR)."""
    return {k: param_text(v) for k, v in rates.px4_params.items()}


def px4_params(path: Path = PX4_PARAMS_FILE) -> dict[str, str]:
    """The shipped PX4 parameters for the paper's vehicle (``NAME -> value`` as written)."""
    return {k: param_text(v) for k, v in read_param_file(path).items()}


def ardupilot_defaults(ardupilot: str | None = None) -> list[Path]:
    """ArduCopter's defaults files, in order: the build's ``copter.parm`` (beside the
    binary, if there) and the shipped one for the paper's vehicle."""
    copter = ardupilot_bin(ardupilot).with_name("copter.parm")
    return [p for p in (copter, ARDUPILOT_PARM_FILE) if p.exists()]

"""The vehicle side of a run from a mission: the simulated vehicle, its sensors and wind,
its flight stack (with onboard loops built from the paper's blocks) and its process."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from qfsitl.compose.blocks import controller_config, nominal_estimates, vehicle_params
from qfsitl.math.rotations import as_vec3
from qfsitl.mavlink.frames import DEFAULT_HOME, Home
from qfsitl.mission import Mission, schema
from sim_vehicle.params import VehicleParams
from sim_vehicle.sensors import SensorConfig
from sim_vehicle.vehicle import Vehicle
from sim_vehicle.wind import WindConfig

if TYPE_CHECKING:  # the flight stack, its links and the bridges: imported where they are built
    from qfsitl.control.onboard import OnboardAutopilot
    from sim_vehicle.bridge.environment import Environment
    from sim_vehicle.flightstack.commander import CommanderConfig
    from sim_vehicle.flightstack.pilot import OnboardFactory
    from sim_vehicle.flightstack.stack import OnboardFlightStack
    from sim_vehicle.links.contract import Partner
    from sim_vehicle.process import VehicleOptions, VehicleProcess

Vec3 = tuple[float, float, float]


def sensor_config(s: schema.Sensors) -> SensorConfig:
    """Sensor noise settings from the mission's ``sensors`` section."""
    return SensorConfig(noise=s.noise, position_std_m=s.position_std_m,
                        velocity_std_m_s=s.velocity_std_m_s, attitude_std_rad=s.attitude_std_rad,
                        rate_std_rad_s=s.rate_std_rad_s, accel_std_m_s2=s.accel_std_m_s2,
                        baro_std_pa=s.baro_std_pa, mag_std_gauss=s.mag_std_gauss)


def wind_config(w: schema.Wind | None) -> WindConfig | None:
    """Wind disturbance, if any."""
    if w is None:
        return None
    return WindConfig(as_vec3(w.velocity_m_s), as_vec3(w.gust_amplitude_m_s),
                      w.gust_period_s, w.drag_coefficient_n_s_m)


def start_pose(mission: Mission) -> tuple[Vec3, float]:
    """Initial vehicle position (m) and yaw (rad)."""
    s = mission.vehicle.start or mission.reference.start
    return (s.x, s.y, s.z), math.radians(s.psi_deg)


def onboard_factory(controller: schema.Controller) -> OnboardFactory:
    """The vehicle's onboard loops for given vehicle parameters: the mission's controller
    design (attitude and position poles, rate) on the nominal parameters."""
    from qfsitl.control.onboard import OnboardAutopilot

    cfg = controller_config(controller)

    def build(params: VehicleParams) -> OnboardAutopilot:
        return OnboardAutopilot(nominal_estimates(params), cfg)

    return build


def _placed_vehicle(params: VehicleParams, physics_rate_hz: float, sensors: SensorConfig,
                    wind: WindConfig | None, seed: int, pos_m: Vec3, psi_rad: float) -> Vehicle:
    """A simulated vehicle reset to ``pos_m`` (m) and yaw ``psi_rad`` (rad)."""
    v = Vehicle(params, physics_rate_hz=physics_rate_hz, sensors=sensors, wind=wind, seed=seed)
    v.reset(pos_m, psi_rad)
    return v


def _commander_config() -> CommanderConfig:
    """The flight stack's default commander settings (imported only when a setup is made:
    ``simulate`` builds a bare vehicle and never imports the flight stack)."""
    from sim_vehicle.flightstack.commander import CommanderConfig

    return CommanderConfig()


@dataclass
class VehicleSetup:
    """Everything the vehicle process is built from; ``from_mission`` fills it."""

    params: VehicleParams = field(default_factory=VehicleParams.default)
    sensors: SensorConfig = field(default_factory=lambda: sensor_config(schema.Sensors()))
    wind: WindConfig | None = None
    seed: int = 0
    control_rate_hz: float = schema.Controller().rate_hz
    physics_rate_hz: float = schema.Vehicle().physics_rate_hz
    start_pos_m: Vec3 = (0.0, 0.0, 0.0)
    start_psi_rad: float = 0.0
    controller: schema.Controller = field(default_factory=schema.Controller)
    commander: CommanderConfig = field(default_factory=lambda: _commander_config())

    @classmethod
    def from_mission(cls, mission: Mission) -> VehicleSetup:
        """The mission's vehicle, sensors, wind, seed, rates, start pose and controller."""
        pos, psi = start_pose(mission)
        return cls(params=vehicle_params(mission), sensors=sensor_config(mission.sensors),
                   wind=wind_config(mission.wind), seed=mission.seed,
                   control_rate_hz=mission.controller.rate_hz,
                   physics_rate_hz=mission.vehicle.physics_rate_hz, start_pos_m=pos,
                   start_psi_rad=psi, controller=mission.controller)

    def build_vehicle(self) -> Vehicle:
        """The simulated vehicle at its start pose."""
        return _placed_vehicle(self.params, self.physics_rate_hz, self.sensors, self.wind,
                               self.seed, self.start_pos_m, self.start_psi_rad)

    def build_flight_stack(self, vehicle: Vehicle, home: Home = DEFAULT_HOME
                           ) -> OnboardFlightStack:
        """The vehicle's flight stack with the mission's onboard loops, its local frame's
        origin at ``home``."""
        from sim_vehicle.flightstack.stack import OnboardFlightStack

        return OnboardFlightStack(vehicle, onboard_factory(self.controller), self.commander,
                                  home=home)

    def build_process(self, opts: VehicleOptions, telemetry: Any) -> VehicleProcess:
        """The vehicle process: vehicle + flight stack + links."""
        from sim_vehicle.process import VehicleProcess

        vehicle = self.build_vehicle()
        return VehicleProcess(opts, vehicle, self.build_flight_stack(vehicle, opts.home),
                              self.control_rate_hz, telemetry)

    def bridge_environment(self, home: Home) -> Environment:
        """A flight stack's sensors around ``home``: the noise of the mission's ``sensors``
        (the truth with ``NO_NOISE``), seeded with the mission's seed."""
        from sim_vehicle.bridge.environment import Environment, NoiseConfig

        return Environment(home, noise=NoiseConfig.from_sensors(self.sensors), seed=self.seed,
                           gravity_m_s2=self.params.gravity_m_s2)

    def build_bridge_process(self, opts: VehicleOptions, telemetry: Any, stack: str, *,
                             port: int | None = None,
                             px4_timeout_s: float | None = None,
                             px4_imu_rate_hz: float | None = None,
                             px4_position_rate_hz: float | None = None,
                             ardupilot_extnav_rate_hz: float | None = None,
                             companion_gate_hz: float | None = None,
                             gate_hold: bool = True) -> VehicleProcess:
        """The vehicle process with a real flight stack as its partner: ``stack`` "px4"
        (simulator_mavlink, TCP ``px4_sim_port(N)``) or "ardupilot" (SIM_JSON, UDP
        ``ardupilot_json_port(N)``); ``port`` another port (0: any free one, tests).
        ``opts.speed`` paces PX4's freewheel (capped at real time), ``opts.lockstep_speed``
        caps PX4's lockstep (None: as fast as it answers); ArduPilot paces itself. The
        vehicle starts on the ground below the start pose (a stack boots there).
        ``px4_timeout_s``: PX4's lockstep timeout (None: ``sim_vehicle.lockstep.PX4_TIMEOUT_S``);
        ``px4_imu_rate_hz``: its HIL_SENSOR rate, its lockstep tick (None:
        ``sim_vehicle.bridge.rates.PX4_IMU_RATE_HZ``); ``px4_position_rate_hz``: the rate of
        its ODOMETRY, the position sensor as external vision (None: none, GPS only).
        ``companion_gate_hz``: a companion at this control rate [Hz] gates the clock
        (``sim_vehicle.bridge.companion_gate``, ``qfsitl run --stack``; None: no gate);
        ``gate_hold`` False: the gate only watches (counts the companion's lags)."""
        from sim_vehicle.bridge import ardupilot_json, px4_hil
        from sim_vehicle.lockstep import PX4_TIMEOUT_S
        from sim_vehicle.process import VehicleProcess

        if px4_timeout_s is None:
            px4_timeout_s = PX4_TIMEOUT_S
        if px4_imu_rate_hz is None:
            px4_imu_rate_hz = px4_hil.PX4_IMU_RATE_HZ
        x, y, _ = self.start_pos_m
        vehicle = dataclasses.replace(self, start_pos_m=(x, y, 0.0)).build_vehicle()
        bridge: Partner
        if stack == "px4":
            cfg = px4_hil.Px4HilConfig(instance=opts.instance, home=opts.home,
                                       lockstep_timeout_s=px4_timeout_s,
                                       imu_rate_hz=px4_imu_rate_hz,
                                       position_rate_hz=px4_position_rate_hz)
            clock = px4_hil.Px4HilClock(vehicle, cfg, self.bridge_environment(opts.home),
                                        telemetry)
            bridge = px4_hil.Px4HilBridge(clock, port=port, speed=opts.speed,
                                          lockstep_speed=opts.lockstep_speed)
        elif stack == "ardupilot":
            aclock = ardupilot_json.ArduPilotJsonClock(
                vehicle, ardupilot_json.ArduPilotJsonConfig(instance=opts.instance), telemetry)
            extnav = None
            if ardupilot_extnav_rate_hz is not None:
                from sim_vehicle.bridge.ardupilot_extnav import ExtNavLink, ExtNavSender

                extnav = ExtNavSender(ExtNavLink(self.bridge_environment(opts.home),
                                                 ardupilot_extnav_rate_hz), opts.instance)
            bridge = ardupilot_json.ArduPilotJsonBridge(aclock, port=port, extnav=extnav)
        else:
            raise ValueError(f"no bridge for {stack!r} (px4 or ardupilot)")
        if companion_gate_hz is None:
            return VehicleProcess(opts, vehicle, None, self.control_rate_hz, telemetry,
                                  bridge=bridge)
        from sim_vehicle.bridge.companion_gate import CompanionGate, GatedPartner, GateRule

        gate = CompanionGate(GateRule.for_rate(companion_gate_hz), opts.instance,
                             hold=gate_hold)
        proc = VehicleProcess(opts, vehicle, None, self.control_rate_hz, telemetry,
                              bridge=GatedPartner(bridge, gate))
        gate.stopped = proc._stopped
        return proc


def build_vehicle(mission: Mission) -> Vehicle:
    """The mission's vehicle, placed at its start pose (as ``VehicleSetup.from_mission``'s,
    without making the flight stack's settings: ``simulate`` imports no flight stack)."""
    pos, psi = start_pose(mission)
    return _placed_vehicle(vehicle_params(mission), mission.vehicle.physics_rate_hz,
                           sensor_config(mission.sensors), wind_config(mission.wind),
                           mission.seed, pos, psi)

"""The whole cascade at its fixed rates: position SMC -> thrust/attitude -> attitude SMC -> mixer.

On a real vehicle (``ControllerConfig.envelope`` set) the cascade is wrapped in PX4's envelope
(``autopilot.control.envelope``): the reference governor turns the setpoint into a feasible
one before the position SMC, the force demand is limited in tilt and thrust after it, and the
rotor commands come from ``Allocator`` (inside [0, rotor_thrust_max_N], roll and pitch first,
yaw given up first, the motor lag led by ``motor_lead_s``). With ``envelope = None`` (the seed's
idealized world) none of this runs and the stages are exactly the seed's.

``Cascade`` is pure: it is stepped once per attitude period with the measured state and the
current position setpoint, and returns the four rotor commands. It has no clock of its own:
the tick count it is given (attitude periods since start) is its time, so the multi-rate timing
is exact whatever drives it (the in-process runner, or the autopilot process on the plant's
clock). The position stage runs on every ``attitude_hz // position_hz``-th tick: once in each
block of that many ticks, at its first tick stepped (a driver that skips ticks, a simulator
stepping slower than attitude_hz, still gets one position step per position period).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from autopilot.control import smc_dob
from autopilot.control.attitude_reference import (DesiredRateEstimator, ThrustAttitudeExtraction,
                                                  propagate)
from autopilot.control.attitude_smc import AttitudeSMC, AttitudeSMCOutput
from autopilot.control.envelope import EnvelopeLimits, ReferenceGovernor, limit_force
from autopilot.control.geometric import GeometricAttitude, GeometricPosition
from autopilot.control.position_smc import PositionSMC, PositionSMCOutput
from autopilot.control.px4_cascade import PX4AttitudeRateControl, PX4PositionControl
from autopilot.control.types import AttitudeLaw, AttitudeReference, PositionSetpoint, VehicleState
from autopilot.mixer import ROTOR_COUNT, Allocator, Mixer
from autopilot.vec import Vec3


@dataclass(frozen=True)
class ControllerConfig:
    """Every number the cascade uses. Units in the names; (3,) tuples are diagonals.

    The model the controller assumes (mass, gravity, inertia, rotor geometry) is part of it:
    the plant has its own copy, so a mismatch between the two is a scenario option.
    """

    mass_kg: float
    gravity_m_s2: float
    inertia_kg_m2: Vec3
    arm_length_m: float
    yaw_moment_coeff_m: float
    k1: float
    k2: float
    rho1: float
    eps1: float
    lambda_1_s: Vec3
    k_omega_Nms: Vec3
    rho2_Nm: float
    eps2_rad_s: float
    k_q_Nm: float
    attitude_law: AttitudeLaw = AttitudeLaw.CONSISTENT
    rate_feedforward: bool = True
    rate_ff_cutoff_hz: float = 0.0
    """Low-pass cutoff of the differenced Ω_d and Ω̇_d (``DesiredRateEstimator``); 0: none (the
    seed's)."""
    kind: str = "smc"
    """Which controller flies: ``smc`` (the seed's cascade) or another registered in
    ``CONTROLLER_KINDS`` (a position stage and an attitude stage with the SMC stages'
    interfaces, run inside the same envelope, extraction, rate feed-forward and allocation)."""
    gains: dict = field(default_factory=dict)
    """The gains of a ``kind`` other than ``smc``, by name (each kind documents its own and
    their defaults); the SMC gains above are ignored by it."""
    rate_ff_source: str = "demand"
    """Where Ω_d and Ω̇_d are differenced from: ``demand``, the Q_d of the position SMC's force
    (the seed's: it carries the feedback terms, and with them the state's noise, amplified 1/T²
    by the second difference), or ``reference``, the Q_d of the setpoint's own force
    m (g e3 − p̈_d) (the trajectory's flat feed-forward: noise-free, blind to the feedback and
    the disturbance compensation). Q_d itself is always the demand's."""
    position_hz: int = 100
    attitude_hz: int = 500
    envelope: EnvelopeLimits | None = None
    """PX4's flight envelope and the rotor-range allocation; None: the seed's idealized world
    (any setpoint flown as given, the wrench mixed unbounded)."""
    rotor_thrust_max_N: float = 0.0
    """Each rotor's full thrust (the vehicle model's); used with ``envelope``."""
    motor_lead_s: float = 0.0
    """Motor-lag compensation: the wrench demand is led by this time constant (the model's
    motor time constant); used with ``envelope``."""
    airmode: bool = False
    """PX4's MC_AIRMODE 1 (roll/pitch): the allocation may raise the collective thrust to keep
    roll and pitch authority; False (PX4's default) only lowers it. Used with ``envelope``."""

    def __post_init__(self) -> None:
        if self.envelope is not None and not self.rotor_thrust_max_N > 0.0:
            raise ValueError("an envelope needs rotor_thrust_max_N > 0 (the vehicle's rotors)")


def check_rate_ratio(fast_name: str, fast_hz: int, slow_name: str, slow_hz: int) -> int:
    """Return fast/slow, or raise ValueError when it is not a positive whole number."""
    if not isinstance(fast_hz, int) or not isinstance(slow_hz, int) or fast_hz <= 0 or slow_hz <= 0:
        raise ValueError(f"{fast_name}={fast_hz!r} and {slow_name}={slow_hz!r} must be positive "
                         "whole numbers of hertz")
    if fast_hz % slow_hz:
        raise ValueError(f"{fast_name}={fast_hz} is not an integer multiple of "
                         f"{slow_name}={slow_hz}: every loop must run on whole ticks of the "
                         "faster one")
    return fast_hz // slow_hz


@dataclass
class CascadeOutput:
    """What one attitude step produced (for telemetry and metrics).

    rotor_thrust_N : (4,) commands. thrust_N : u1. torque_Nm : (3,) τ. reference : the outer
    loop's latest output. desired_attitude : Q_d at this tick (propagated). position : the
    latest position-stage output. attitude : this step's attitude-stage output.
    """

    rotor_thrust_N: tuple[float, float, float, float]
    thrust_N: float
    torque_Nm: Vec3
    reference: AttitudeReference
    desired_attitude: tuple[float, float, float, float]
    position: PositionSMCOutput
    attitude: AttitudeSMCOutput
    position_updated: bool = field(default=False)
    setpoint: PositionSetpoint | None = None
    """The setpoint the position stage flew (the governor's output on a real vehicle)."""
    saturated: bool = False
    """The allocation gave something up this step (a rotor command at a limit)."""

    @property
    def attitude_error(self) -> tuple[float, float, float, float]:
        """Q̃ = (η_e, q_e), the attitude stage's error: ``attitude.error``."""
        return self.attitude.error


@dataclass(frozen=True)
class ControllerKind:
    """A controller the cascade can fly: factories of its two stages from the configuration.

    position(config) -> an object with ``update(state, setpoint) -> PositionSMCOutput`` (the
    force F, NED, that the rotors produce against: body z along F, u1 = ‖F‖; its sliding
    variable or error signal; the position error) and ``loop_gain_times_period(T)``.
    attitude(config) -> an object with ``update(attitude, body_rate, desired, desired_rate,
    desired_accel) -> AttitudeSMCOutput`` (τ FRD; its sliding variable or error signal; Q̃
    with q_e ≥ 0; Ω̃) and ``loop_gain_times_period(T)``. Stages may hold state (integrators);
    ``reset()``, when they have one, is called with the cascade's.
    """

    position: object
    attitude: object
    description: str = ""


def _smc_position(c: "ControllerConfig") -> PositionSMC:
    return PositionSMC(c.mass_kg, c.gravity_m_s2, c.k1, c.k2, c.rho1, c.eps1)


def _smc_attitude(c: "ControllerConfig") -> AttitudeSMC:
    return AttitudeSMC(c.inertia_kg_m2, c.lambda_1_s, c.k_omega_Nms, c.rho2_Nm, c.eps2_rad_s,
                       c.k_q_Nm, c.attitude_law)


CONTROLLER_KINDS: dict[str, ControllerKind] = {
    "smc": ControllerKind(_smc_position, _smc_attitude, "the seed's sliding-mode cascade"),
    "geometric": ControllerKind(GeometricPosition.from_config, GeometricAttitude.from_config,
                                "Lee, Leok and McClamroch's geometric controller on SE(3) "
                                "(CDC 2010): autopilot/control/geometric.py"),
    "px4": ControllerKind(PX4PositionControl.from_config, PX4AttitudeRateControl.from_config,
                          "PX4's cascade: position P, velocity PID, quaternion attitude P, "
                          "rate PID: autopilot/control/px4_cascade.py"),
    "smc_dob": ControllerKind(smc_dob.make_position, smc_dob.make_attitude,
                              "the seed's SMC with a disturbance observer fed forward in each "
                              "stage (autopilot/control/smc_dob.py)"),
}
"""Every controller a scenario's ``controller.kind`` may name (and CTRL_KIND's values)."""


def make_stages(config: ControllerConfig):
    """(position stage, attitude stage) of ``config.kind``; ValueError for an unknown kind."""
    kind = CONTROLLER_KINDS.get(config.kind)
    if kind is None:
        raise ValueError(f"controller kind {config.kind!r} is not one of "
                         f"{sorted(CONTROLLER_KINDS)}")
    return kind.position(config), kind.attitude(config)


class Cascade:
    """The SMC cascade. ``step(tick, state, setpoint)`` once per attitude period."""

    def __init__(self, config: ControllerConfig) -> None:
        self.config = config
        self.position_divider = check_rate_ratio("attitude_hz", config.attitude_hz,
                                                 "position_hz", config.position_hz)
        self.attitude_period_s = 1.0 / config.attitude_hz
        self.position, self.attitude = make_stages(config)
        self.extraction = ThrustAttitudeExtraction()
        self.rates = DesiredRateEstimator(config.rate_feedforward, config.rate_ff_cutoff_hz)
        # the reference's own attitude and rates (rate_ff_source = "reference")
        self.reference_extraction = ThrustAttitudeExtraction()
        self.reference_rates = DesiredRateEstimator(config.rate_feedforward,
                                                    config.rate_ff_cutoff_hz)
        self.mixer = Mixer(config.arm_length_m, config.yaw_moment_coeff_m)
        self.governor: ReferenceGovernor | None = None
        self.allocator: Allocator | None = None
        if config.envelope is not None:
            self.governor = ReferenceGovernor(config.envelope, 1.0 / config.position_hz)
            self.allocator = Allocator(config.arm_length_m, config.yaw_moment_coeff_m,
                                       config.rotor_thrust_max_N, self.attitude_period_s,
                                       config.motor_lead_s, config.airmode)
        self._reference: AttitudeReference | None = None
        self._position_out: PositionSMCOutput | None = None
        self._setpoint: PositionSetpoint | None = None
        self._position_block: int | None = None  # tick // position_divider of the last run

    def configure(self, config: ControllerConfig) -> None:
        """Take new gains (a PARAM_SET) from the next step on, keeping the references and the
        differencing state: the flight goes on without a reset. New envelope limits act on the
        governor's next step. Rates, the vehicle model and whether there is an envelope cannot
        change in flight (ValueError)."""
        fixed = ("position_hz", "attitude_hz", "mass_kg", "gravity_m_s2", "inertia_kg_m2",
                 "arm_length_m", "yaw_moment_coeff_m", "rotor_thrust_max_N", "motor_lead_s")
        changed = [name for name in fixed if getattr(config, name) != getattr(self.config, name)]
        if (config.envelope is None) != (self.config.envelope is None):
            changed.append("envelope")
        if changed:
            raise ValueError(f"cannot change {', '.join(changed)} in flight")
        if self.governor is not None:
            self.governor.limits = config.envelope  # type: ignore[assignment]
        if self.allocator is not None:
            self.allocator.airmode = config.airmode
        if config.kind == self.config.kind and config.gains == self.config.gains and \
                config.kind != "smc":
            self.config = config  # a stateful kind keeps its stages (integrators) on a new SMC_*
        else:
            position, attitude = make_stages(config)
            self.position, self.attitude, self.config = position, attitude, config
        for rates in (self.rates, self.reference_rates):
            rates.feedforward = config.rate_feedforward
            rates.cutoff_hz = config.rate_ff_cutoff_hz

    def reset(self, state: VehicleState) -> None:
        """Forget the past (references, differencing): start as if switched on in ``state``."""
        self.extraction.reset(state.attitude)
        self.rates.reset()
        for stage in (self.position, self.attitude):
            reset = getattr(stage, "reset", None)
            if reset is not None:
                reset()
        self.reference_extraction.reset(state.attitude)
        self.reference_rates.reset()
        if self.governor is not None:
            self.governor.reset(state)
        if self.allocator is not None:
            self.allocator.reset()
        self._reference = None
        self._position_out = None
        self._position_block = None

    def _reference_feedforward(self, time_s: float, setpoint: PositionSetpoint, q_d,
                               thrust_N: float) -> AttitudeReference:
        """Q_d (the demand's) with Ω_d and Ω̇_d differenced from the setpoint's own attitude,
        that of the force m (g e3 − p̈_d) the position SMC asks for at zero error."""
        c = self.config
        a = setpoint.acceleration_m_s2
        force = (-c.mass_kg * a[0], -c.mass_kg * a[1], c.mass_kg * (c.gravity_m_s2 - a[2]))
        _, q_ref = self.reference_extraction.update(force, setpoint.yaw_rad)
        ff = self.reference_rates.update(time_s, q_ref, thrust_N)
        return AttitudeReference(attitude=q_d, body_rate_rad_s=ff.body_rate_rad_s,
                                 body_accel_rad_s2=ff.body_accel_rad_s2, thrust_N=thrust_N,
                                 time_s=time_s)

    def step(self, tick: int, state: VehicleState, setpoint: PositionSetpoint) -> CascadeOutput:
        """Run the stages due at attitude tick ``tick`` (time = tick / attitude_hz)."""
        time_s = tick * self.attitude_period_s
        updated = False
        # consecutive ticks: exactly when tick % position_divider == 0 (after the first step)
        block = tick // self.position_divider
        if self._reference is None or block != self._position_block:
            self._position_block = block
            envelope = self.config.envelope
            if envelope is None:
                self._position_out = self.position.update(state, setpoint)
                force = self._position_out.force_N
            else:
                setpoint = self.governor.update(state, setpoint)  # type: ignore[union-attr]
                self._position_out = self.position.update(state, setpoint)
                force = limit_force(self._position_out.force_N, envelope,
                                    ROTOR_COUNT * self.config.rotor_thrust_max_N)
            self._setpoint = setpoint
            thrust, q_d = self.extraction.update(force, setpoint.yaw_rad)
            if self.config.rate_ff_source == "reference":
                self._reference = self._reference_feedforward(time_s, setpoint, q_d, thrust)
            else:
                self._reference = self.rates.update(time_s, q_d, thrust)
            updated = True
        reference = self._reference
        q_d = propagate(reference, time_s)
        att = self.attitude.update(state.attitude, state.body_rate_rad_s, q_d,
                                   reference.body_rate_rad_s, reference.body_accel_rad_s2)
        allocator = self.allocator
        if allocator is None:
            rotors = self.mixer.mix(reference.thrust_N, att.torque_Nm)
            saturated = False
        else:
            rotors = allocator.allocate(reference.thrust_N, att.torque_Nm)
            saturated = allocator.saturated
        # the fields in order (rotor_thrust_N, thrust_N, torque_Nm, reference,
        # desired_attitude, position, attitude, position_updated, setpoint, saturated):
        # positional, as a class called with keywords builds a dict of them first
        return CascadeOutput(rotors, reference.thrust_N, att.torque_Nm, reference, q_d,
                             self._position_out, att, updated,  # type: ignore[arg-type]
                             self._setpoint, saturated)

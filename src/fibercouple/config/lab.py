"""The real optical table: each axis' controller, the meters (or a cavity's scope), timeouts, retries, the laser."""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import Field, model_validator

from fibercouple.config.base import _Section
from fibercouple.optics import paper_data


class ActuatorConfig(_Section):
    """One motorised axis: a KST101 stepper cube, a channel of a KIM101 piezo cube or a motor of a Picomotor 8742."""

    name: str = Field(description="Axis name; the list's names must equal testbed.axis_names, in order.")
    kind: str = Field(
        "kst101",
        description="The controller: kst101 (a stepper cube, one axis), kim101 (a piezo-inertia cube) or "
        "picomotor8742 (a Picomotor controller): four channels each, one moving at a time; or a kind another package "
        "registers. Checked against its kind (fibercouple.bench.lab.kinds) before anything is opened.",
    )
    serial: str = Field(
        description="The controller's serial number (a KST101's or KIM101's 8 digits, the last word of an 8742's "
        "*IDN?)."
    )
    channel: int | None = Field(
        None, ge=1, le=4, description="The channel (1–4) of a kim101 or picomotor8742 axis; none for a KST101."
    )
    connection: str | None = Field(
        None,
        description="How to reach it: the serial number (Windows), /dev/ttyUSBn or a pyserial URL such as "
        "socket://127.0.0.1:47101; none = the serial number. An 8742: HOST or HOST:PORT (Ethernet) or usb:N.",
    )
    model: str | None = Field(None, description="Expected model string of the controller; none = the kind's.")
    address: int | None = Field(
        None,
        ge=1,
        le=31,
        description="A picomotor8742 on a daisy chain (RS-485): its address (1–31); the controllers of one chain share "
        "the connection of the one that is cabled to the computer. None: the controller at the connection alone.",
    )


#: The meters: a Thorlabs PM100/PM160, or any SCPI instrument whose query returns a number (a DMM on a photodiode).
MeterKind = Literal["thorlabs-pm", "scpi"]
#: The settings of an scpi meter only (a thorlabs-pm is read with ``MEAS:POW?`` in watts, as it is).
SCPI_ONLY = ("query", "setup", "scale", "offset", "valid_min", "valid_max")


class MeterConfig(_Section):
    """A meter on VISA (pyvisa-py): a Thorlabs PM100/PM160, or any SCPI instrument (a voltmeter on a photodiode)."""

    kind: MeterKind = Field(
        "thorlabs-pm", description="thorlabs-pm (MEAS:POW?, the wavelength set) or scpi (the query given here)."
    )
    resource: str = Field(description="VISA resource, e.g. USB0::0x1313::0x807B::1922851::0::INSTR.")
    serial: str = Field(description="Expected serial number (the third field of *IDN?).")
    model: str | None = Field(
        None, description="Expected model (the second field of *IDN?); none = PM160 (thorlabs-pm); needed for scpi."
    )
    query: str = Field("MEAS:VOLT:DC?", description="scpi: the query of one reading.")
    setup: list[str] = Field(
        default_factory=list, description="scpi: commands sent once after *CLS at start-up (a range, an NPLC)."
    )
    scale: float = Field(
        1.0, allow_inf_nan=False, description="scpi: a reading is scale × the instrument's number + offset."
    )
    offset: float = Field(0.0, allow_inf_nan=False, description="scpi: see scale (the photodiode's dark signal).")
    valid_min: float | None = Field(
        None, allow_inf_nan=False, description="scpi: a number below this is over range (not a reading)."
    )
    valid_max: float | None = Field(
        None, allow_inf_nan=False, description="scpi: a number above this is over range (a saturated photodiode)."
    )

    @model_validator(mode="after")
    def _settings_of_the_kind(self) -> MeterConfig:
        if self.kind == "scpi" and self.model is None:
            raise ValueError(
                f"lab: the scpi meter {self.serial} needs its model (the second field of its *IDN? reply), so that "
                "another instrument at that address is refused"
            )
        if self.kind == "scpi" and self.scale == 0:
            raise ValueError(f"lab: the scpi meter {self.serial} has scale = 0, which makes every reading the offset")
        if self.kind == "thorlabs-pm":
            # What differs from the defaults (a saved config writes every key: being present is not being set).
            fields = MeterConfig.model_fields
            set_here = [k for k in SCPI_ONLY if getattr(self, k) != fields[k].get_default(call_default_factory=True)]
            if set_here == ["query"] and self.query.strip().upper() == "MEAS:POW?":
                set_here = []  # what a thorlabs-pm is read with anyway
            if set_here:
                raise ValueError(
                    f"lab: the meter {self.serial} is a thorlabs-pm, which reads MEAS:POW? in watts; {set_here[0]} is "
                    f'a setting of kind = "scpi": remove {set_here[0]}, or set kind = "scpi"'
                )
        if self.valid_min is not None and self.valid_max is not None and self.valid_min >= self.valid_max:
            raise ValueError(
                f"lab: the meter {self.serial} has valid_min = {self.valid_min:g} ≥ valid_max = {self.valid_max:g}"
            )
        return self

    @property
    def expected_model(self) -> str:
        """The model string the meter must report: ``model``, or PM160 for a thorlabs-pm."""
        return self.model or "PM160"


#: The oscilloscope families whose waveform queries the scope driver speaks, and the model each expects by default.
SCOPE_FAMILIES = {"rigol": "DS1104Z", "keysight": "DSOX1204G", "tektronix": "TBS2104"}
ScopeFamily = Literal["rigol", "keysight", "tektronix"]


class ScopeConfig(_Section):
    """An oscilloscope on a cavity's transmission photodiode while its length is scanned (``[lab.scope]``).

    It replaces the fiber meter: each reading is one triggered trace, and the efficiency is the mode-matching, HG00's
    peak over the sum of every mode's peak (:func:`fibercouple.optics.cavity.matching_from_trace`), so it needs no
    input power. Times are from the trigger (the scan's ramp).
    """

    family: ScopeFamily = Field(
        description="The waveform commands: rigol (DS1000Z/MSO5000, :WAV:DATA?), keysight (InfiniiVision, "
        ":WAVeform:DATA?) or tektronix (TBS/MDO, CURVe?)."
    )
    resource: str = Field(description="VISA resource, e.g. TCPIP::192.168.1.40::5555::SOCKET or USB0::...::INSTR.")
    serial: str = Field(description="Expected serial number (the third field of *IDN?).")
    model: str | None = Field(
        None,
        description="Expected model (the second field of *IDN?); none = the family's (DS1104Z, DSOX1204G, TBS2104).",
    )
    channel: int = Field(1, ge=1, le=4, description="The channel of the transmission photodiode.")
    fsr_s: float = Field(
        gt=0, allow_inf_nan=False, description="How long one free spectral range of the scan takes on the trace (s)."
    )
    hg00_at_s: float = Field(
        allow_inf_nan=False, description="When HG00's resonance comes on the trace, from the trigger (s)."
    )
    hg00_tolerance_fsr: float = Field(
        0.01,
        gt=0,
        lt=0.5,
        allow_inf_nan=False,
        description="How far HG00's peak may lie from hg00_at_s (free spectral ranges): the ramp's jitter and drift.",
    )
    finesse: float = Field(gt=1, allow_inf_nan=False, description="The cavity's finesse (the peaks' width).")
    floor_v: float = Field(
        0.01, gt=0, allow_inf_nan=False, description="Peaks lower than this are noise, not modes (V): 5 × the noise."
    )
    acquire_timeout_s: float = Field(
        2.0, gt=0, le=600, allow_inf_nan=False, description="Give up on a trace that has not triggered by then (s)."
    )
    record_points: int = Field(
        1200,
        ge=100,
        le=1_000_000,
        description="The points of one trace over the whole record, set at start-up and read back (Keysight's "
        ":WAVeform:POINts, a Tektronix record length); a Rigol in NORMal mode always gives its screen's 1200.",
    )

    @property
    def expected_model(self) -> str:
        """The model string the scope must report: ``model``, or the family's."""
        return self.model or SCOPE_FAMILIES[self.family]

    def detuning_fsr(self, times_s: NDArray[np.float64]) -> NDArray[np.float64]:
        """Each time of a trace (s from the trigger) as its detuning from HG00's resonance (FSR), the ramp straight."""
        return np.asarray((np.asarray(times_s, dtype=np.float64) - self.hg00_at_s) / self.fsr_s, dtype=np.float64)


class LabConfig(_Section):
    """The real optical table: devices, calibration and the laser check."""

    actuators: list[ActuatorConfig] = Field(default_factory=list)
    fiber_meter: MeterConfig | None = None
    reference_meter: MeterConfig | None = None
    scope: ScopeConfig | None = Field(
        None, description="A cavity's trace instead of a fiber meter (the reference meter still watches the laser)."
    )
    wavelength_nm: float = Field(1064.0, gt=0, description="Set on both meters at start-up.")
    calibration_slope: float = Field(
        paper_data.REFERENCE_CALIBRATION_SLOPE,
        gt=0,
        description="a in P_input = a·P_ref + b (the paper's, March 2024).",
    )
    calibration_offset_w: float = Field(
        paper_data.REFERENCE_CALIBRATION_OFFSET_W, description="b in P_input = a·P_ref + b (W)."
    )
    laser_min_reference_w: float = Field(3e-4, ge=0, description="Pause below this reference power (W).")
    laser_resume_reference_w: float = Field(3.5e-4, ge=0, description="Resume at or above this (W).")
    # Every time below is finite and bounded: an infinite timeout turns a safety stop off, and sleeps beyond these
    # bounds overflow the timers they feed.
    laser_settle_s: float = Field(
        2.0, ge=0, le=3600, allow_inf_nan=False, description="Wait after the laser is back before going on (s)."
    )
    laser_poll_s: float = Field(
        1.0, gt=0, le=600, allow_inf_nan=False, description="Sleep between reference checks while paused (s)."
    )
    laser_timeout_s: float = Field(
        600.0, gt=0, le=86_400, allow_inf_nan=False, description="Give up after the laser has been off this long (s)."
    )
    sample_period_s: float = Field(
        0.002,
        ge=0,
        le=10,
        allow_inf_nan=False,
        description="Pause between in-motion readings (s); 0 reads as fast as the meter answers.",
    )
    poll_period_s: float = Field(
        0.002, gt=0, le=10, allow_inf_nan=False, description="Pause between 'still moving?' queries (s)."
    )
    settle_s: float = Field(
        0.005,
        ge=0,
        le=60,
        allow_inf_nan=False,
        description="Wait after all axes stopped before the settled reading (s).",
    )
    move_timeout_s: float = Field(
        30.0,
        gt=0,
        le=3600,
        allow_inf_nan=False,
        description="A move that takes longer, and longer than twice its travel at the controllers' step rates, is "
        "stopped (s).",
    )
    io_timeout_s: float = Field(1.0, gt=0, le=600, allow_inf_nan=False, description="Timeout of one device query (s).")
    retries: int = Field(
        3, ge=0, le=10, description="Retries of a failed device query (at most 10: a silent controller ends the run)."
    )
    retry_backoff_s: float = Field(
        0.2,
        ge=0,
        le=5,
        allow_inf_nan=False,
        description="First wait before a retry; doubles each time, up to 5 s (s).",
    )

    @model_validator(mode="after")
    def _laser_pair(self) -> LabConfig:
        # Separate suspend and resume thresholds, validated as a pair (as Bluesky's suspenders do).
        if self.laser_resume_reference_w < self.laser_min_reference_w:
            raise ValueError(
                f"lab.laser_resume_reference_w={self.laser_resume_reference_w} is below "
                f"lab.laser_min_reference_w={self.laser_min_reference_w}: the laser must be back above the pause "
                "threshold before training resumes"
            )
        return self

    @model_validator(mode="after")
    def _one_instrument_each(self) -> LabConfig:
        # One motor driven as two axes would move two mirrors' worth with one motor (and lock itself out). A KIM101
        # drives four motors: its axes share the serial number, each on its own channel, all of the one kind.
        seen: dict[tuple[str, int | None], str] = {}
        kinds: dict[str, ActuatorConfig] = {}
        for actuator in self.actuators:
            first = kinds.setdefault(actuator.serial, actuator)
            if first.kind != actuator.kind:
                raise ValueError(
                    f"lab.actuators: axes {first.name} ({first.kind}) and {actuator.name} ({actuator.kind}) name the "
                    f"same controller {actuator.serial}; one controller is of one kind"
                )
            key = (actuator.serial, actuator.channel)
            if key in seen:
                where = f"channel {actuator.channel} of " if actuator.channel is not None else ""
                raise ValueError(
                    f"lab.actuators: axes {seen[key]} and {actuator.name} both name {where}the controller "
                    f"{actuator.serial}; each axis needs its own motor (its own serial number, or channel)"
                )
            seen[key] = actuator.name
        names = [a.name for a in self.actuators]
        if len(set(names)) != len(names):
            twice = sorted({n for n in names if names.count(n) > 1})
            raise ValueError(f"lab.actuators: the axis name {twice[0]!r} is given twice; each axis needs its own name")
        if self.scope is not None and self.fiber_meter is not None:
            raise ValueError(
                "lab: [lab.scope] and [lab.fiber_meter] are both given; a table reads either a fiber's power or a "
                "cavity's trace: remove one"
            )
        meters = [m for m in (self.fiber_meter, self.reference_meter) if m is not None]
        if len(meters) == 2 and meters[0].serial == meters[1].serial:
            raise ValueError(
                f"lab.fiber_meter and lab.reference_meter both name the meter {meters[0].serial}; they must be two "
                "meters (one behind the fiber, one on the reference arm)"
            )
        return self

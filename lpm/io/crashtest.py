"""A crash test as read from an export: metadata, channels, and the chosen acceleration."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

BARRIER_TEST_TYPES = ("VTB",)
UNKNOWN_TEST_TYPE = "UNK"  # a blank or unknown configuration, and every CSV pulse


@dataclass(frozen=True)
class ChannelInfo:
    """One INSTRUMENTATION record of an EV5 export (one curve).

    Attributes follow the EV5 field names: vehicle number (0 = barrier), curve number, sensor
    type, location, attachment, axis, units, prefilter [Hz], first and last sample numbers, the
    sampling interval [s], data status (AM, CF, QD, NO), channel status (P, R) and comment.
    """

    vehicle: int
    curve: int
    sensor_type: str
    location: str
    attachment: str
    axis: str
    x_units: str
    y_units: str
    prefilter_hz: float | None
    first_sample: int
    last_sample: int
    delt_s: float
    data_status: str
    channel_status: str
    comment: str

    @property
    def n_samples(self) -> int:
        """Number of samples the channel file must hold."""
        return self.last_sample - self.first_sample + 1

    @property
    def usable(self) -> bool:
        """False for channels marked failed (CF) or not installed (NO)."""
        return self.data_status not in ("CF", "NO")

    def label(self) -> str:
        """Short description, e.g. ``93 FLLR XG (LEFT REAR SEAT CROSSMEMBER X)``."""
        return f"{self.curve} {self.attachment} {self.axis} ({self.comment})"


@dataclass(frozen=True)
class CrashTest:
    """A crash test with its chosen acceleration channel.

    Attributes
    ----------
    test_number : str
        The database test number (e.g. ``10146``).
    title : str
        The test title.
    test_type : str
        Test configuration: ``VTB`` vehicle-to-barrier, ``VTV`` vehicle-to-vehicle, ``UNK``
        blank or unknown (and every CSV pulse).
    impact_speed_kmh : float
        Closing speed [km/h].
    mass_kg : float
        Test mass of vehicle 1 [kg].
    channels : list of ChannelInfo
        Every channel's metadata.
    chosen : list of ChannelInfo
        The channel(s) whose mean is the acceleration.
    time_s : numpy.ndarray
        Sample times [s], 0 at first contact.
    acceleration_mps2 : numpy.ndarray
        Vehicle X acceleration [m/s^2] (positive forward, so a frontal pulse is negative).
    source : str
        Where it was read from.
    choice_note : str
        Why these channels were chosen.
    extra : dict
        Further header fields of the format.
    warnings : list of str
        What a user should know about the input (e.g. a requested channel that is not the
        vehicle structure's).
    """

    test_number: str
    title: str
    test_type: str
    impact_speed_kmh: float
    mass_kg: float
    channels: list[ChannelInfo]
    chosen: list[ChannelInfo]
    time_s: np.ndarray
    acceleration_mps2: np.ndarray
    source: str
    choice_note: str = ""
    extra: dict[str, str] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    @property
    def is_barrier(self) -> bool:
        """True for a test known to be a rigid-barrier test."""
        return self.test_type in BARRIER_TEST_TYPES

    @property
    def is_csv(self) -> bool:
        """True for a CSV pulse (no export metadata)."""
        return self.source.lower().endswith(".csv")

    @property
    def sample_interval_s(self) -> float:
        """Sampling interval [s]: the median of the time steps (robust to rounded times)."""
        return float(np.median(np.diff(self.time_s)))

    def channel(self, curve: int) -> ChannelInfo:
        """The metadata of curve number ``curve``."""
        for info in self.channels:
            if info.curve == curve:
                return info
        raise KeyError(curve)

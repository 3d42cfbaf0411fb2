//! Acquisition settings: the raw CONFIG/CONFIG_SET fields as they travel on the wire, and
//! the validated `BoardConfig`. `RawConfig::validate` is the one rule that decides which
//! NACK code a bad CONFIG_SET earns.

use crate::packet::NackCode;

/// Slowest output rate a board accepts.
pub const RATE_HZ_MIN: u16 = 1;

/// Fastest output rate a board accepts.
pub const RATE_HZ_MAX: u16 = 200;

/// Field range of the magnetometer chips; on the wire as its µT value (u16).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Range {
    /// ±200 µT full scale.
    Ut200,
    /// ±500 µT full scale.
    Ut500,
}

impl Range {
    /// Every range, in wire-value order.
    pub const ALL: [Range; 2] = [Range::Ut200, Range::Ut500];

    /// Full-scale field in µT (also the wire value).
    pub fn range_ut(self) -> u16 {
        match self {
            Range::Ut200 => 200,
            Range::Ut500 => 500,
        }
    }

    /// The range whose full scale is `range_ut`, if the board has one.
    pub fn from_range_ut(range_ut: u16) -> Option<Range> {
        Range::ALL.into_iter().find(|r| r.range_ut() == range_ut)
    }

    /// Field of one LSB in µT (range / 8192).
    pub fn ut_per_count(self) -> f64 {
        f64::from(self.range_ut()) / crate::units::FULL_SCALE_COUNTS
    }
}

/// Number of conversions the board averages into one output sample; on the wire as that
/// number (u8).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Averaging {
    X1,
    X2,
    X4,
    X8,
    X16,
}

impl Averaging {
    /// Every averaging setting, ascending.
    pub const ALL: [Averaging; 5] = [Averaging::X1, Averaging::X2, Averaging::X4, Averaging::X8, Averaging::X16];

    /// Conversions per output sample (also the wire value).
    pub fn samples(self) -> u8 {
        match self {
            Averaging::X1 => 1,
            Averaging::X2 => 2,
            Averaging::X4 => 4,
            Averaging::X8 => 8,
            Averaging::X16 => 16,
        }
    }

    /// The setting that averages `samples` conversions, if the board has one.
    pub fn from_samples(samples: u8) -> Option<Averaging> {
        Averaging::ALL.into_iter().find(|a| a.samples() == samples)
    }
}

/// CONFIG / CONFIG_SET fields exactly as on the wire. Any value is representable so that
/// a bad request (rate 0, range 300) can be sent, decoded and NACKed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct RawConfig {
    pub rate_hz: u16,
    pub range_ut: u16,
    pub averaging: u8,
    pub streaming: bool,
}

impl RawConfig {
    /// The validated settings, or the NACK code the board must answer with. Fields are
    /// checked in wire order (rate, range, averaging), so the first bad one is reported.
    pub fn validate(&self) -> Result<BoardConfig, NackCode> {
        if !(RATE_HZ_MIN..=RATE_HZ_MAX).contains(&self.rate_hz) {
            return Err(NackCode::RateOutOfRange);
        }
        let range = Range::from_range_ut(self.range_ut).ok_or(NackCode::RangeInvalid)?;
        let averaging = Averaging::from_samples(self.averaging).ok_or(NackCode::AveragingInvalid)?;
        Ok(BoardConfig { rate_hz: self.rate_hz, range, averaging, streaming: self.streaming })
    }
}

/// Acquisition settings known to be valid; built only through `RawConfig::validate` (or
/// `DEFAULT`), so holding one means the rate is within `RATE_HZ_MIN..=RATE_HZ_MAX`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct BoardConfig {
    rate_hz: u16,
    range: Range,
    averaging: Averaging,
    streaming: bool,
}

impl BoardConfig {
    /// Power-up settings of a v1 board: 100 Sa/s, ±500 µT, no averaging, not streaming.
    pub const DEFAULT: BoardConfig =
        BoardConfig { rate_hz: 100, range: Range::Ut500, averaging: Averaging::X1, streaming: false };

    pub fn rate_hz(&self) -> u16 {
        self.rate_hz
    }

    pub fn range(&self) -> Range {
        self.range
    }

    pub fn averaging(&self) -> Averaging {
        self.averaging
    }

    pub fn streaming(&self) -> bool {
        self.streaming
    }

    /// Interval between DATA frames while streaming, in µs (rounded down).
    pub fn sample_period_us(&self) -> u64 {
        1_000_000 / u64::from(self.rate_hz)
    }

    /// The same settings with streaming switched on or off.
    pub fn with_streaming(self, streaming: bool) -> BoardConfig {
        BoardConfig { streaming, ..self }
    }

    /// True when `other` samples the same way (rate, range, averaging), ignoring streaming.
    pub fn same_acquisition(&self, other: &BoardConfig) -> bool {
        self.rate_hz == other.rate_hz && self.range == other.range && self.averaging == other.averaging
    }

    /// These settings as CONFIG fields.
    pub fn to_raw(&self) -> RawConfig {
        RawConfig {
            rate_hz: self.rate_hz,
            range_ut: self.range.range_ut(),
            averaging: self.averaging.samples(),
            streaming: self.streaming,
        }
    }
}

impl Default for BoardConfig {
    fn default() -> Self {
        BoardConfig::DEFAULT
    }
}

impl From<BoardConfig> for RawConfig {
    fn from(config: BoardConfig) -> Self {
        config.to_raw()
    }
}

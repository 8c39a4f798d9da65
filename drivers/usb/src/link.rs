//! The seam between the protocol code and USB: a [`Link`] (control path) and a [`BulkStream`]
//! (event data with several transfers in flight). [`crate::nusb_link`] implements them on real
//! hardware, [`crate::model`] on simulated cameras, so everything above this file is tested
//! without a USB stack.

use std::fmt;
use std::time::Duration;

/// USB connection speed as the host reports it.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash)]
pub enum Speed {
    /// 1.5 Mbit/s.
    Low,
    /// 12 Mbit/s.
    Full,
    /// 480 Mbit/s (USB 2).
    High,
    /// 5 Gbit/s (USB 3).
    Super,
    /// 10 Gbit/s.
    SuperPlus,
    /// Not reported by the platform.
    Unknown,
}

impl Speed {
    /// Short name for listings (`usb2`, `usb3`, …).
    pub fn name(self) -> &'static str {
        match self {
            Speed::Low => "low",
            Speed::Full => "full",
            Speed::High => "usb2-high",
            Speed::Super => "usb3",
            Speed::SuperPlus => "usb3-plus",
            Speed::Unknown => "unknown",
        }
    }
}

/// Why a USB operation failed.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum LinkError {
    /// The device went away (unplugged, powered off, reset).
    Disconnected,
    /// The endpoint (or the control request) stalled.
    Stall,
    /// No answer in time.
    Timeout,
    /// The operating system refused access (permissions: see firmware-notes/udev.md).
    PermissionDenied(String),
    /// Another process or a kernel driver holds the device.
    Busy(String),
    /// The device answered something the protocol does not allow.
    Protocol(String),
    /// Anything else the platform reported.
    Other(String),
}

impl fmt::Display for LinkError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LinkError::Disconnected => f.write_str("device disconnected"),
            LinkError::Stall => f.write_str("endpoint stalled"),
            LinkError::Timeout => f.write_str("timed out"),
            LinkError::PermissionDenied(s) => write!(
                f,
                "permission denied ({s}); install the udev rules from firmware-notes/udev.md"
            ),
            LinkError::Busy(s) => write!(f, "device busy ({s}): is another program using it?"),
            LinkError::Protocol(s) => write!(f, "protocol error: {s}"),
            LinkError::Other(s) => f.write_str(s),
        }
    }
}

impl std::error::Error for LinkError {}

/// How the event endpoint is read.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub struct StreamConfig {
    /// Bytes per bulk transfer (a multiple of the endpoint's max packet size: 1024 at USB 3).
    pub transfer_len: usize,
    /// Transfers kept submitted at all times.
    pub in_flight: usize,
    /// How long [`BulkStream::advance`] waits for a completion before reporting "no data yet".
    pub poll: Duration,
}

impl StreamConfig {
    /// OpenEB's EVK4 setting: 20 transfers of 128 KiB (drivers-prophesee.md §2.2).
    pub const PROPHESEE: StreamConfig = StreamConfig {
        transfer_len: 128 * 1024,
        in_flight: 20,
        poll: Duration::from_millis(100),
    };
    /// iniVation: libcaer uses 8 × 8 KiB; we keep 16 × 16 KiB for headroom
    /// (drivers-inivation.md §2).
    pub const INIVATION: StreamConfig = StreamConfig {
        transfer_len: 16 * 1024,
        in_flight: 16,
        poll: Duration::from_millis(100),
    };
}

/// The control path of one opened, claimed camera (interface 0). Requests are serialised by
/// `&mut self` (Treuzell answers are matched only by order).
pub trait Link: Send {
    /// Vendor control-IN request on endpoint 0 (bmRequestType 0xC0); returns the bytes read.
    fn control_in(
        &mut self,
        request: u8,
        value: u16,
        index: u16,
        buf: &mut [u8],
    ) -> Result<usize, LinkError>;

    /// Vendor control-OUT request on endpoint 0 (bmRequestType 0x40).
    fn control_out(
        &mut self,
        request: u8,
        value: u16,
        index: u16,
        data: &[u8],
    ) -> Result<(), LinkError>;

    /// Writes one bulk-OUT transfer (Treuzell requests).
    fn bulk_out(&mut self, endpoint: u8, data: &[u8]) -> Result<(), LinkError>;

    /// Reads one bulk-IN transfer into `buf` (Treuzell answers); returns its length.
    fn bulk_in(
        &mut self,
        endpoint: u8,
        buf: &mut [u8],
        timeout: Duration,
    ) -> Result<usize, LinkError>;

    /// CLEAR_FEATURE(ENDPOINT_HALT) on `endpoint` (discards stale data before streaming).
    fn clear_halt(&mut self, endpoint: u8) -> Result<(), LinkError>;

    /// Waits `d` between register writes. The hardware link sleeps; the model records it.
    fn delay(&mut self, d: Duration);

    /// Starts reading `endpoint` with `config.in_flight` transfers submitted.
    fn open_stream(
        &mut self,
        endpoint: u8,
        config: StreamConfig,
    ) -> Result<Box<dyn BulkStream>, LinkError>;
}

/// Bulk-IN event data with transfers in flight. The buffers are allocated once when the stream
/// starts and resubmitted as they are consumed: no allocation per transfer.
pub trait BulkStream: Send {
    /// Hands the current buffer back for resubmission and waits (up to the configured poll
    /// time) for the next completed transfer. `Ok(true)`: [`BulkStream::current`] holds new
    /// data; `Ok(false)`: nothing arrived in time (an idle camera); `Err`: the stream is over
    /// (unplug, stall, fault); later calls keep returning the error.
    fn advance(&mut self) -> Result<bool, LinkError>;

    /// The bytes of the last completed transfer (empty before the first).
    fn current(&self) -> &[u8];

    /// Cancels every pending transfer and waits for them (before the interface is released).
    fn cancel(&mut self);

    /// Transfers completed so far.
    fn completed(&self) -> u64;
}

//! [`Link`] and [`BulkStream`] on real hardware through `nusb` (pure Rust, usbfs on Linux).

use std::collections::HashMap;
use std::time::Duration;

use nusb::transfer::{Buffer, Bulk, ControlIn, ControlOut, ControlType, In, Out, Recipient};
use nusb::{Endpoint, MaybeFuture};

use crate::discovery::DeviceEntry;
use crate::link::{BulkStream, Link, LinkError, Speed, StreamConfig};
use crate::source::Bus;

const CONTROL_TIMEOUT: Duration = Duration::from_secs(1);

fn from_error(e: nusb::Error, what: &str) -> LinkError {
    match e.kind() {
        nusb::ErrorKind::Disconnected => LinkError::Disconnected,
        nusb::ErrorKind::PermissionDenied => LinkError::PermissionDenied(format!("{what}: {e}")),
        nusb::ErrorKind::Busy => LinkError::Busy(format!("{what}: {e}")),
        _ => LinkError::Other(format!("{what}: {e}")),
    }
}

fn from_transfer(e: nusb::transfer::TransferError) -> LinkError {
    use nusb::transfer::TransferError as T;
    match e {
        T::Disconnected => LinkError::Disconnected,
        T::Stall => LinkError::Stall,
        T::Cancelled => LinkError::Timeout,
        other => LinkError::Other(other.to_string()),
    }
}

fn speed(s: Option<nusb::Speed>) -> Speed {
    match s {
        Some(nusb::Speed::Low) => Speed::Low,
        Some(nusb::Speed::Full) => Speed::Full,
        Some(nusb::Speed::High) => Speed::High,
        Some(nusb::Speed::Super) => Speed::Super,
        Some(nusb::Speed::SuperPlus) => Speed::SuperPlus,
        _ => Speed::Unknown,
    }
}

/// The machine's USB bus.
#[derive(Copy, Clone, Debug, Default)]
pub struct NusbBus;

impl Bus for NusbBus {
    fn list(&self) -> Result<Vec<DeviceEntry>, LinkError> {
        let devices = nusb::list_devices()
            .wait()
            .map_err(|e| from_error(e, "listing USB devices"))?;
        Ok(devices
            .map(|d| DeviceEntry {
                vid: d.vendor_id(),
                pid: d.product_id(),
                bcd_device: d.device_version(),
                location: format!("{}-{}", d.busnum(), d.device_address()),
                usb_serial: d.serial_number().map(str::to_string),
                speed: speed(d.speed()),
            })
            .collect())
    }

    fn open(&self, entry: &DeviceEntry) -> Result<Box<dyn Link>, LinkError> {
        let what = format!("{:04x}:{:04x} at {}", entry.vid, entry.pid, entry.location);
        let info = nusb::list_devices()
            .wait()
            .map_err(|e| from_error(e, "listing USB devices"))?
            .find(|d| format!("{}-{}", d.busnum(), d.device_address()) == entry.location)
            .ok_or(LinkError::Disconnected)?;
        let device = info.open().wait().map_err(|e| from_error(e, &what))?;
        let interface = device
            .detach_and_claim_interface(0)
            .wait()
            .map_err(|e| from_error(e, &what))?;
        Ok(Box::new(NusbLink {
            device,
            interface,
            outs: HashMap::new(),
            ins: HashMap::new(),
        }))
    }
}

/// An opened device with interface 0 claimed.
pub struct NusbLink {
    device: nusb::Device,
    interface: nusb::Interface,
    outs: HashMap<u8, Endpoint<Bulk, Out>>,
    ins: HashMap<u8, Endpoint<Bulk, In>>,
}

impl Link for NusbLink {
    fn control_in(
        &mut self,
        request: u8,
        value: u16,
        index: u16,
        buf: &mut [u8],
    ) -> Result<usize, LinkError> {
        let data = self
            .device
            .control_in(
                ControlIn {
                    control_type: ControlType::Vendor,
                    recipient: Recipient::Device,
                    request,
                    value,
                    index,
                    length: buf.len() as u16,
                },
                CONTROL_TIMEOUT,
            )
            .wait()
            .map_err(from_transfer)?;
        let n = data.len().min(buf.len());
        buf[..n].copy_from_slice(&data[..n]);
        Ok(n)
    }

    fn control_out(
        &mut self,
        request: u8,
        value: u16,
        index: u16,
        data: &[u8],
    ) -> Result<(), LinkError> {
        self.device
            .control_out(
                ControlOut {
                    control_type: ControlType::Vendor,
                    recipient: Recipient::Device,
                    request,
                    value,
                    index,
                    data,
                },
                CONTROL_TIMEOUT,
            )
            .wait()
            .map_err(from_transfer)
    }

    fn bulk_out(&mut self, endpoint: u8, data: &[u8]) -> Result<(), LinkError> {
        if !self.outs.contains_key(&endpoint) {
            let ep = self
                .interface
                .endpoint::<Bulk, Out>(endpoint)
                .map_err(|e| from_error(e, "control OUT endpoint"))?;
            self.outs.insert(endpoint, ep);
        }
        let ep = self.outs.get_mut(&endpoint).expect("inserted");
        let c = ep.transfer_blocking(Buffer::from(data.to_vec()), CONTROL_TIMEOUT);
        c.status.map_err(from_transfer)
    }

    fn bulk_in(
        &mut self,
        endpoint: u8,
        buf: &mut [u8],
        timeout: Duration,
    ) -> Result<usize, LinkError> {
        if !self.ins.contains_key(&endpoint) {
            let ep = self
                .interface
                .endpoint::<Bulk, In>(endpoint)
                .map_err(|e| from_error(e, "control IN endpoint"))?;
            self.ins.insert(endpoint, ep);
        }
        let ep = self.ins.get_mut(&endpoint).expect("inserted");
        let mps = ep.max_packet_size().max(1);
        let len = buf.len().div_ceil(mps) * mps;
        let c = ep.transfer_blocking(ep.allocate(len), timeout);
        c.status.map_err(from_transfer)?;
        let n = c.buffer.len().min(buf.len());
        buf[..n].copy_from_slice(&c.buffer[..n]);
        Ok(n)
    }

    fn clear_halt(&mut self, endpoint: u8) -> Result<(), LinkError> {
        let mut ep = self
            .interface
            .endpoint::<Bulk, In>(endpoint)
            .map_err(|e| from_error(e, "data endpoint"))?;
        ep.clear_halt()
            .wait()
            .map_err(|e| from_error(e, "clear halt"))
    }

    fn delay(&mut self, d: Duration) {
        std::thread::sleep(d);
    }

    fn open_stream(
        &mut self,
        endpoint: u8,
        config: StreamConfig,
    ) -> Result<Box<dyn BulkStream>, LinkError> {
        let mut ep = self
            .interface
            .endpoint::<Bulk, In>(endpoint)
            .map_err(|e| from_error(e, "data endpoint"))?;
        let mps = ep.max_packet_size().max(1);
        let len = config.transfer_len.div_ceil(mps) * mps;
        for _ in 0..config.in_flight.max(1) {
            let b = ep.allocate(len);
            ep.submit(b);
        }
        Ok(Box::new(NusbStream {
            ep,
            current: None,
            poll: config.poll,
            failed: None,
            completed: 0,
        }))
    }
}

/// Bulk-IN streaming on nusb: the buffers allocated at start are resubmitted after use.
pub struct NusbStream {
    ep: Endpoint<Bulk, In>,
    current: Option<Buffer>,
    poll: Duration,
    failed: Option<LinkError>,
    completed: u64,
}

impl BulkStream for NusbStream {
    fn advance(&mut self) -> Result<bool, LinkError> {
        if let Some(e) = &self.failed {
            return Err(e.clone());
        }
        if let Some(mut b) = self.current.take() {
            b.clear();
            self.ep.submit(b);
        }
        if self.ep.pending() == 0 {
            let e = LinkError::Other("no transfer pending".into());
            self.failed = Some(e.clone());
            return Err(e);
        }
        let Some(c) = self.ep.wait_next_complete(self.poll) else {
            return Ok(false);
        };
        match c.status {
            Ok(()) => {
                self.completed += 1;
                self.current = Some(c.buffer);
                Ok(true)
            }
            Err(e) => {
                // Deliver what arrived before the error; the error follows on the next call.
                let e = from_transfer(e);
                self.failed = Some(e.clone());
                if c.actual_len > 0 {
                    self.current = Some(c.buffer);
                    return Ok(true);
                }
                Err(e)
            }
        }
    }

    fn current(&self) -> &[u8] {
        self.current.as_deref().unwrap_or(&[])
    }

    fn cancel(&mut self) {
        self.ep.cancel_all();
        while self.ep.pending() > 0 {
            if self.ep.wait_next_complete(Duration::from_secs(1)).is_none() {
                break;
            }
        }
        if self.failed.is_none() {
            self.failed = Some(LinkError::Other("stream cancelled".into()));
        }
    }

    fn completed(&self) -> u64 {
        self.completed
    }
}

//! Which USB devices are event cameras (VID/PID tables of drivers-prophesee.md §1 and
//! drivers-inivation.md §1).

use crate::inivation::Family;
use crate::link::Speed;

/// The driver a device needs.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash)]
pub enum DeviceKind {
    /// Prophesee Treuzell board (EVK4, EVK3, and IMX636 cameras that behave like an EVK4).
    Treuzell,
    /// iniVation DAVIS / DVXplorer.
    Inivation(Family),
}

/// A known VID/PID.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub struct KnownDevice {
    /// Vendor id.
    pub vid: u16,
    /// Product id.
    pub pid: u16,
    /// Vendor name.
    pub vendor: &'static str,
    /// Model as named in the sources.
    pub model: &'static str,
    /// Driver.
    pub kind: DeviceKind,
    /// How it synchronises with a second camera.
    pub sync: &'static str,
}

/// Every device sdevo drives.
pub const KNOWN: [KnownDevice; 7] = [
    KnownDevice {
        vid: 0x04b4,
        pid: 0x00f5,
        vendor: "Prophesee",
        model: "EVK4",
        kind: DeviceKind::Treuzell,
        sync: "sync in/out (master/slave, configurable)",
    },
    KnownDevice {
        vid: 0x04b4,
        pid: 0x00f4,
        vendor: "Prophesee",
        model: "EVK3",
        kind: DeviceKind::Treuzell,
        sync: "sync in/out (master/slave, configurable)",
    },
    KnownDevice {
        vid: 0x31f7,
        pid: 0x0003,
        vendor: "CenturyArks",
        model: "SilkyEvCam HD",
        kind: DeviceKind::Treuzell,
        sync: "sync in/out (as EVK4, unconfirmed)",
    },
    KnownDevice {
        vid: 0x1409,
        pid: 0x8e00,
        vendor: "IDS",
        model: "uEye XCP-E (IMX636)",
        kind: DeviceKind::Treuzell,
        sync: "sync in/out (as EVK4, unconfirmed)",
    },
    KnownDevice {
        vid: 0x152a,
        pid: 0x841a,
        vendor: "iniVation",
        model: "DAVIS (FX3)",
        kind: DeviceKind::Inivation(Family::DavisFx3),
        sync: "sync connector (role set by cabling; timestamp reset from master)",
    },
    KnownDevice {
        vid: 0x152a,
        pid: 0x841b,
        vendor: "iniVation",
        model: "DAVIS (FX2)",
        kind: DeviceKind::Inivation(Family::DavisFx2),
        sync: "sync connector (role set by cabling; timestamp reset from master)",
    },
    KnownDevice {
        vid: 0x152a,
        pid: 0x8419,
        vendor: "iniVation",
        model: "DVXplorer",
        kind: DeviceKind::Inivation(Family::Dvxplorer),
        sync: "sync connector (role set by cabling; timestamp reset from master)",
    },
];

/// The table entry for `vid:pid`.
pub fn lookup(vid: u16, pid: u16) -> Option<&'static KnownDevice> {
    KNOWN.iter().find(|k| k.vid == vid && k.pid == pid)
}

/// Devices that are cameras in a state sdevo cannot drive (boot loaders, blank chips).
pub fn unusable(vid: u16, pid: u16) -> Option<&'static str> {
    match (vid, pid) {
        (0x04b4, 0x00f3) => Some("Cypress CX3/FX3 boot loader: the camera has no firmware loaded"),
        (0x04b4, 0x4720) => Some("Cypress flash programmer: a firmware update is in progress"),
        (0x04b4, 0x8613) | (0x04b4, 0x0053) => Some("blank Cypress FX2/FX3: no firmware"),
        (0x04b4, 0x00f1) | (0x04b4, 0x00bc) => {
            Some("legacy Prophesee FX3 board: needs a closed OpenEB plugin")
        }
        (0x03fd, 0x5832) | (0x1fc9, 0x5838) => Some("Prophesee EVK2/RDK2: not supported yet"),
        (0x152a, 0x8400) => Some("DVS128: older protocol, not supported"),
        _ => None,
    }
}

/// A device on the bus, before opening it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DeviceEntry {
    /// Vendor id.
    pub vid: u16,
    /// Product id.
    pub pid: u16,
    /// bcdDevice (iniVation: the low byte is the firmware version).
    pub bcd_device: u16,
    /// Bus and address (`3-7`), for messages.
    pub location: String,
    /// iSerialNumber string, when the platform shows it without opening.
    pub usb_serial: Option<String>,
    /// Negotiated speed.
    pub speed: Speed,
}

impl DeviceEntry {
    /// The table entry, if sdevo drives this device.
    pub fn known(&self) -> Option<&'static KnownDevice> {
        lookup(self.vid, self.pid)
    }
}

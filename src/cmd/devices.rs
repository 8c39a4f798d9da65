//! `sdevo devices`: the event cameras on USB, with vendor, model, serial, firmware, USB speed
//! and how they synchronise.

use anyhow::Result;
use clap::Args;
use serde_json::{Value, json};
use usb::{Bus, DeviceReport, NO_CAMERAS};

/// Arguments of `sdevo devices`.
#[derive(Args, Debug)]
pub struct DevicesArgs {
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// Lists the cameras on the machine's USB bus.
pub fn run(args: &DevicesArgs, _quiet: bool) -> Result<()> {
    print!("{}", render(&usb::nusb_link::NusbBus, args.json));
    Ok(())
}

fn to_json(r: &DeviceReport) -> Value {
    json!({
        "vendor": r.vendor,
        "model": r.model,
        "serial": r.serial,
        "firmware": r.firmware,
        "usb_speed": r.entry.speed.name(),
        "sync": r.sync,
        "vid": format!("{:04x}", r.entry.vid),
        "pid": format!("{:04x}", r.entry.pid),
        "location": r.entry.location,
        "problem": r.problem,
    })
}

/// The listing of `bus` as printed (a table, or JSON).
pub fn render(bus: &dyn Bus, json: bool) -> String {
    let (list, error) = match usb::list_cameras(bus) {
        Ok(l) => (l, None),
        Err(e) => (Vec::new(), Some(format!("USB is not available: {e}"))),
    };
    if json {
        let mut v = json!({ "cameras": list.iter().map(to_json).collect::<Vec<_>>() });
        if list.is_empty() {
            v["message"] = json!(NO_CAMERAS);
        }
        if let Some(e) = &error {
            v["error"] = json!(e);
        }
        return format!("{}\n", serde_json::to_string_pretty(&v).unwrap_or_default());
    }
    let mut out = String::new();
    if let Some(e) = error {
        out.push_str(&e);
        out.push('\n');
    }
    if list.is_empty() {
        out.push_str(NO_CAMERAS);
        out.push('\n');
        return out;
    }
    for r in &list {
        out.push_str(&format!(
            "{} {}  serial {}  firmware {}  {}  {:04x}:{:04x} at {}\n  sync: {}\n",
            r.vendor,
            r.model,
            if r.serial.is_empty() { "?" } else { &r.serial },
            if r.firmware.is_empty() {
                "?"
            } else {
                &r.firmware
            },
            r.entry.speed.name(),
            r.entry.vid,
            r.entry.pid,
            r.entry.location,
            r.sync
        ));
        if let Some(p) = &r.problem {
            out.push_str(&format!("  problem: {p}\n"));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use usb::model::{ModelBus, ModelCamera, ModelKind};

    #[test]
    fn empty_bus_explains_the_udev_rule() {
        let text = render(&ModelBus::new(Vec::new()), false);
        assert!(
            text.contains("no event cameras found") && text.contains("udev"),
            "{text}"
        );
        let v: Value = serde_json::from_str(&render(&ModelBus::new(Vec::new()), true)).unwrap();
        assert_eq!(v["cameras"].as_array().unwrap().len(), 0);
        assert!(v["message"].as_str().unwrap().contains("udev"));
    }

    #[test]
    fn lists_models_as_table_and_json() {
        let bus = ModelBus::new(vec![
            ModelCamera::new(ModelKind::Evk4, "00ca0009"),
            ModelCamera::new(ModelKind::Davis346, "DAV00042").deny_access(),
        ]);
        let text = render(&bus, false);
        assert!(text.contains("Prophesee EVK4 (IMX636)  serial 00ca0009  firmware 3.9.0  usb3"));
        assert!(text.contains("problem: permission denied"), "{text}");
        let v: Value = serde_json::from_str(&render(&bus, true)).unwrap();
        let cams = v["cameras"].as_array().unwrap();
        assert_eq!(cams.len(), 2);
        assert_eq!(cams[0]["serial"], "00ca0009");
        assert_eq!(cams[0]["usb_speed"], "usb3");
        assert_eq!(cams[1]["vid"], "152a");
        assert_eq!(cams[1]["serial"], "DAV00042");
    }
}

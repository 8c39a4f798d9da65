//! Bring-up sequences against the device models: the registers and parameters the driver
//! writes, in order, are the documented ones (drivers-prophesee.md §4, drivers-inivation.md §5).

mod common;

use std::collections::HashMap;

use events::EventSource;
use usb::model::{BusOp, ModelCamera, ModelKind};
use usb::{BiasConfig, UsbConfig};

#[derive(Copy, Clone, Debug)]
enum Op {
    W(u32, u32),
    F(u32, u32, u32),
    D(u64),
    R(u32),
}

/// The bus operations `ops` produce on a register file `regs` (fields are read-modify-write).
fn expand(ops: &[Op], regs: &mut HashMap<u32, u32>) -> Vec<BusOp> {
    let mut out = Vec::new();
    for &op in ops {
        match op {
            Op::W(a, v) => {
                regs.insert(a, v);
                out.push(BusOp::RegWrite(a, v));
            }
            Op::F(a, v, m) => {
                let old = regs.get(&a).copied().unwrap_or(0);
                let new = (old & !m) | (v & m);
                regs.insert(a, new);
                out.push(BusOp::RegRead(a));
                out.push(BusOp::RegWrite(a, new));
            }
            Op::D(us) => out.push(BusOp::Delay(us)),
            Op::R(a) => out.push(BusOp::RegRead(a)),
        }
    }
    out
}

fn regs_only(log: &[BusOp]) -> Vec<BusOp> {
    log.iter()
        .filter(|o| matches!(o, BusOp::RegRead(_) | BusOp::RegWrite(..) | BusOp::Delay(_)))
        .cloned()
        .collect()
}

fn hex(s: &str) -> Option<u32> {
    let s = s.trim().trim_start_matches("mask").trim();
    u32::from_str_radix(s.strip_prefix("0x")?, 16).ok()
}

/// Parses one ISSD table (`#### name` under `marker`) of the spec into ops.
fn spec_sequence(spec: &str, marker: &str, name: &str) -> Vec<Op> {
    let start = spec.find(marker).expect("section");
    let at = start
        + spec[start..]
            .find(&format!("#### {name}\n"))
            .expect("table");
    let mut ops = Vec::new();
    for line in spec[at..].lines().skip(1) {
        if line.starts_with("####") || line.starts_with("---") || line.starts_with("EVK3 with") {
            break;
        }
        let cells: Vec<&str> = line
            .trim()
            .trim_matches('|')
            .split('|')
            .map(str::trim)
            .collect();
        if cells.len() < 5 || cells[0].parse::<u32>().is_err() {
            continue;
        }
        let (a, v, m) = (hex(cells[2]), hex(cells[3]), hex(cells[4]));
        ops.push(match cells[1] {
            "write" => Op::W(a.unwrap(), v.unwrap()),
            "write-field" => Op::F(a.unwrap(), v.unwrap(), m.unwrap()),
            "read (expect)" => Op::R(a.unwrap()),
            "delay" => Op::D(cells[3].split_whitespace().next().unwrap().parse().unwrap()),
            other => panic!("unknown op {other}"),
        });
    }
    assert!(!ops.is_empty(), "{name}: no rows parsed");
    ops
}

const IMX636_START: [Op; 5] = [
    Op::W(0xB000, 0x2F9),
    Op::W(0x9028, 0),
    Op::F(0x9008, 0x645, 1),
    Op::W(0x002C, 0x0022_C724),
    Op::F(0x0004, 0xF000_5442, 0x400),
];
const IMX636_STOP: [Op; 7] = [
    Op::F(0x0004, 0xF000_5042, 0x400),
    Op::W(0x002C, 0x0022_C324),
    Op::W(0x9028, 2),
    Op::D(1000),
    Op::F(0x9008, 0x644, 1),
    Op::W(0xB000, 0x2F8),
    Op::D(300),
];

fn model_regs(kind: ModelKind) -> HashMap<u32, u32> {
    let m = ModelCamera::new(kind, "1");
    let mut r = HashMap::new();
    for a in [
        0x14, 0xF128, 0x800, 0x218, 0x1000, 0x1004, 0x100C, 0x1010, 0x1014, 0x1018, 0x101C, 0x1020,
    ] {
        r.insert(a, m.reg(a));
    }
    r
}

#[test]
fn evk4_start_and_stop_write_the_documented_sequences() {
    let cam = ModelCamera::new(ModelKind::Evk4, "00ca0009");
    let mut src = common::source(std::slice::from_ref(&cam), UsbConfig::default());
    src.open().expect("open");
    let mut regs: HashMap<u32, u32> = HashMap::new();
    // The register state the start sequence meets is whatever open left: replay the log.
    for op in cam.log() {
        if let BusOp::RegWrite(a, v) = op {
            regs.insert(a, v);
        }
    }
    for (a, v) in model_regs(ModelKind::Evk4) {
        regs.entry(a).or_insert(v);
    }
    cam.clear_log();
    let _streams = src.start().expect("start");
    let mut want = vec![
        BusOp::ClearHalt(0x81),
        BusOp::StreamOpen(0x81, 128 * 1024, 20),
    ];
    want.extend(expand(&IMX636_START, &mut regs));
    assert_eq!(cam.log(), want, "EVK4 start");
    cam.clear_log();
    src.stop().expect("stop");
    assert_eq!(
        regs_only(&cam.log()),
        expand(&IMX636_STOP, &mut regs),
        "EVK4 stop"
    );
}

#[test]
fn evk4_open_runs_openeb_stop_destroy_init_from_the_spec() {
    let Some(spec) = common::spec("drivers-prophesee.md") else {
        return;
    };
    let marker = "### 4.2 ISSD sequences for IMX636";
    let cam = ModelCamera::new(ModelKind::Evk4, "00ca0009");
    let mut src = common::source(
        std::slice::from_ref(&cam),
        UsbConfig {
            serials: vec!["00ca0009".into()],
            ..UsbConfig::default()
        },
    );
    src.open().expect("open");
    let log = cam.log();
    // The serial lookup (a probe), then open: version, serial, device count, compatible.
    let props: Vec<&BusOp> = log
        .iter()
        .filter(|o| matches!(o, BusOp::Property(_)))
        .collect();
    assert_eq!(
        props,
        [0x79, 0x72, 0x10003, 0x79, 0x72, 0x10000, 0x10003]
            .map(BusOp::Property)
            .iter()
            .collect::<Vec<_>>()
    );
    let mut regs = model_regs(ModelKind::Evk4);
    let mut want = vec![BusOp::RegRead(0x14), BusOp::RegRead(0xF128)];
    for name in ["stop", "destroy", "init"] {
        want.extend(expand(&spec_sequence(&spec, marker, name), &mut regs));
    }
    // Standalone time base (0x9008 [10:1] ← 100<<4 | external_mode), trigger input off,
    // factory biases read, trigger input on (for stereo checks and downstream sync).
    want.extend(expand(
        &[Op::F(0x9008, 0x644, 0x7FE), Op::F(0x7004, 0, 0x400)],
        &mut regs,
    ));
    for a in [0x1010, 0x1018, 0x1014, 0x1004, 0x100C, 0x1020] {
        want.push(BusOp::RegRead(a));
    }
    want.extend(expand(&[Op::F(0x7004, 0x400, 0x400)], &mut regs));
    assert_eq!(regs_only(&log), want);
    assert_eq!(spec_sequence(&spec, marker, "init").len(), 81);
}

#[test]
fn evk3_gen31_sequences_match_the_spec() {
    let cam = ModelCamera::new(ModelKind::Evk3, "00ab0001");
    let mut src = common::source(std::slice::from_ref(&cam), UsbConfig::default());
    let info = src.open().expect("open").clone();
    assert_eq!((info.cameras[0].width, info.cameras[0].height), (640, 480));
    let mut regs: HashMap<u32, u32> = model_regs(ModelKind::Evk3);
    for op in cam.log() {
        if let BusOp::RegWrite(a, v) = op {
            regs.insert(a, v);
        }
    }
    if let Some(spec) = common::spec("drivers-prophesee.md") {
        let marker = "### 4.4 EVK3 with Gen3.1";
        let mut r2 = model_regs(ModelKind::Evk3);
        let mut want = vec![BusOp::RegRead(0x800)];
        for name in ["stop", "destroy", "init"] {
            want.extend(expand(&spec_sequence(&spec, marker, name), &mut r2));
        }
        let got = regs_only(&cam.log());
        assert_eq!(&got[..want.len()], &want[..], "Gen3.1 open");
    }
    cam.clear_log();
    let _s = src.start().expect("start");
    let start = [
        Op::F(0, 0x1107, 1),
        Op::F(0, 0x41107, 0x40000),
        Op::F(0, 0xC1107, 0x80000),
        Op::W(0x0008, 0x300),
        Op::W(0x0238, 1),
        Op::W(0x0204, 0x2B),
        Op::D(250_000),
        Op::W(0x0248, 0xC8),
    ];
    assert_eq!(regs_only(&cam.log()), expand(&start, &mut regs));
    cam.clear_log();
    src.stop().expect("stop");
    let stop = [
        Op::W(0x0204, 0x23),
        Op::W(0x0238, 0),
        Op::W(0x0008, 0x100),
        Op::F(0, 0x81107, 0x40000),
        Op::F(0, 0x81106, 1),
    ];
    assert_eq!(regs_only(&cam.log()), expand(&stop, &mut regs));
}

fn params(log: &[BusOp]) -> Vec<BusOp> {
    log.iter()
        .filter(|o| !matches!(o, BusOp::ParamRead(..)))
        .cloned()
        .collect()
}

#[test]
fn davis346_start_is_dvs_only_then_timestamp_reset() {
    let cam = ModelCamera::new(ModelKind::Davis346, "DAV00001");
    let mut src = common::source(std::slice::from_ref(&cam), UsbConfig::default());
    src.open().expect("open");
    let open = cam.log();
    // Version checks and identification come first, before any write.
    let first_write = open
        .iter()
        .position(|o| matches!(o, BusOp::ParamWrite(..)))
        .unwrap();
    for r in [
        (6, 0),
        (6, 7),
        (6, 1),
        (6, 2),
        (1, 0),
        (1, 1),
        (1, 2),
        (6, 3),
        (6, 5),
        (3, 0),
    ] {
        assert!(
            open[..first_write].contains(&BusOp::ParamRead(r.0, r.1)),
            "{r:?}"
        );
    }
    // libcaer's DAVIS346 defaults: ONBN 0x5FFF, OFFBN 0x401F, drop on stall.
    assert!(open.contains(&BusOp::ParamWrite(5, 11, 0x5FFF)));
    assert!(open.contains(&BusOp::ParamWrite(5, 12, 0x401F)));
    assert!(open.contains(&BusOp::ParamWrite(0, 5, 1)));
    cam.clear_log();
    let _s = src.start().expect("start");
    use BusOp::{ClearHalt, Delay, ParamWrite as P, StreamOpen};
    let want = vec![
        P(1, 3, 0),
        P(2, 4, 0),
        P(3, 2, 0),
        P(3, 3, 0),
        P(3, 4, 0),
        P(4, 0, 0),
        P(0, 0, 0),
        P(0, 1, 0),
        P(9, 0, 0),
        P(0, 3, 0),
        Delay(10_000),
        ClearHalt(0x82),
        StreamOpen(0x82, 16 * 1024, 16),
        P(0, 3, 1),
        Delay(200_000),
        P(9, 0, 1),
        P(0, 1, 1),
        P(0, 0, 1),
        Delay(50_000),
        P(1, 3, 1),
        P(4, 0, 1),
        // Timestamp reset pulse, one 0xC2 request with two entries.
        P(0, 2, 1),
        P(0, 2, 0),
    ];
    assert_eq!(params(&cam.log()), want);
    assert_eq!(cam.param(2, 4), 0, "APS stays off");
    assert_eq!(cam.param(3, 2), 0, "IMU off by default");
    cam.clear_log();
    src.stop().expect("stop");
    let stop = vec![
        P(1, 3, 0),
        P(2, 4, 0),
        P(3, 2, 0),
        P(3, 3, 0),
        P(3, 4, 0),
        P(4, 0, 0),
        P(0, 0, 0),
        P(0, 1, 0),
        P(9, 0, 0),
        P(0, 3, 0),
    ];
    assert_eq!(params(&cam.log())[..stop.len()], stop[..]);
}

#[test]
fn dvxplorer_start_ends_in_stream_mode_and_imu_is_optional() {
    let cam = ModelCamera::new(ModelKind::Dvxplorer, "DXA00001");
    let mut src = common::source(
        std::slice::from_ref(&cam),
        UsbConfig {
            imu: true,
            ..UsbConfig::default()
        },
    );
    let info = src.open().expect("open").clone();
    assert_eq!(info.cameras[0].model, "DVXplorer");
    let open = params(&cam.log());
    let pos = |op: BusOp| {
        open.iter()
            .position(|o| *o == op)
            .unwrap_or_else(|| panic!("{op:?}"))
    };
    // Chip out of reset before the sensor init, MGROUP compression, digital restart last.
    assert!(pos(BusOp::ParamWrite(0, 3, 1)) < pos(BusOp::ParamWrite(5, 0x000D, 0x24)));
    assert!(open.contains(&BusOp::ParamWrite(5, 0x3067, 0x80)));
    assert!(pos(BusOp::ParamWrite(5, 0x3201, 2)) > pos(BusOp::ParamWrite(5, 0x3500, 1)));
    assert!(
        open.contains(&BusOp::ParamWrite(0, 5, 0)),
        "DVXplorer default: stall, not drop"
    );
    cam.clear_log();
    let _s = src.start().expect("start");
    let log = params(&cam.log());
    let tail: Vec<BusOp> = log[log.len() - 7..].to_vec();
    use BusOp::ParamWrite as P;
    assert_eq!(
        tail,
        [
            P(3, 2, 1),
            P(3, 3, 1),
            P(3, 4, 1),
            P(4, 0, 1),
            P(5, 0x3000, 2),
            P(0, 2, 1),
            P(0, 2, 0)
        ]
    );
    assert_eq!(cam.param(5, 0x3000), 2);
    cam.clear_log();
    src.stop().expect("stop");
    assert_eq!(params(&cam.log())[0], P(5, 0x3000, 0));
}

#[test]
fn bias_file_overrides_reach_the_registers() {
    let file = "bias_diff_on = 20\n[00ca0009]\nbias_fo = -10\n";
    let cfg = BiasConfig::parse(file, "test.bias").unwrap();
    let cam = ModelCamera::new(ModelKind::Evk4, "00ca0009");
    let mut src = common::source(
        std::slice::from_ref(&cam),
        UsbConfig {
            biases: cfg,
            ..UsbConfig::default()
        },
    );
    src.open().expect("open");
    assert_eq!(cam.reg(0x1010), 0x11A1_0000 | (0x66 + 20));
    assert_eq!(cam.reg(0x1004), 0x11A1_0000 | (0x53 - 10));
    // Out of OpenEB's range: refused with the bias named.
    let cam = ModelCamera::new(ModelKind::Evk4, "00ca0009");
    let cfg = BiasConfig::parse("bias_hpf = 300\n", "t").unwrap();
    let mut src = common::source(
        std::slice::from_ref(&cam),
        UsbConfig {
            biases: cfg,
            ..UsbConfig::default()
        },
    );
    let e = src.open().unwrap_err().to_string();
    assert!(e.contains("bias_hpf"), "{e}");
    // DAVIS by libcaer name; DVXplorer by preset.
    let cam = ModelCamera::new(ModelKind::Davis346, "D1");
    let cfg = BiasConfig::parse("ONBN = 0x5A0F\n", "t").unwrap();
    let mut src = common::source(
        std::slice::from_ref(&cam),
        UsbConfig {
            biases: cfg,
            ..UsbConfig::default()
        },
    );
    src.open().expect("open");
    assert_eq!(cam.param(5, 11), 0x5A0F);
    let cam = ModelCamera::new(ModelKind::Dvxplorer, "X1");
    let cfg = BiasConfig::parse("preset = high\n", "t").unwrap();
    let mut src = common::source(
        std::slice::from_ref(&cam),
        UsbConfig {
            biases: cfg,
            ..UsbConfig::default()
        },
    );
    src.open().expect("open");
    assert_eq!((cam.param(5, 0x001C), cam.param(5, 0x001E)), (0x05, 0x03));
}

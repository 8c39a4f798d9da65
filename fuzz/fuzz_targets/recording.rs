//! The MCAP and ROS 1 bag readers, and the EventPacket decoders behind them, on any bytes.
#![no_main]
use std::io::Cursor;
use std::path::Path;

use recording::{Scanner, inspect_scanner};

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    if let Ok(s) = Scanner::from_reader(Path::new("fuzz"), Box::new(Cursor::new(data.to_vec()))) {
        let _ = inspect_scanner(s, 0, true, |_| {});
    }
});

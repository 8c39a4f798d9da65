//! Sans-io decoders and encoders for event-camera wire formats: bytes in, events out. Nothing
//! here reads files or talks to USB, so the same code serves live cameras, recordings and fuzzing.
//!
//! Every decoder keeps its state across arbitrary chunk boundaries (a USB transfer or a ROS
//! message may end in the middle of a word or a vector group), never panics on corrupt input,
//! counts what it had to skip, and drops data before its first time reference.
//!
//! Prophesee: [`evt3`] (EVT 3.0), [`evt2`] (EVT 2.0, with an encoder), [`evt21`] (EVT 2.1, both
//! byte orders) and [`raw`] (the `.raw` file header, which says which of them follows);
//! [`dat`] (`.dat` CD records).
//! iniVation: [`libcaer`], [`libcaer_cmp`] and [`inivation`] (DAVIS and DVXplorer USB words).
//! Fixed-size records: [`legacy`] (`mono`, `trigger`, ROS 1 `dvs_msgs/EventArray`).
#![warn(missing_docs)]

pub mod dat;
pub mod digest;
pub mod evt2;
pub mod evt21;
pub mod evt3;
mod framing;
pub mod inivation;
pub mod legacy;
pub mod libcaer;
pub mod libcaer_cmp;
pub mod raw;

use events::EventBatch;

/// The payload encodings of `event_camera_msgs/EventPacket` and our own files.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash)]
pub enum Encoding {
    /// Prophesee EVT 3.0: 16-bit stateful words.
    Evt3,
    /// Prophesee EVT 2.0: 32-bit words.
    Evt2,
    /// Prophesee EVT 2.1: 64-bit vectorised words.
    Evt21,
    /// libcaer polarity events, 8 bytes each (u32 data word, i32 timestamp).
    Libcaer,
    /// event_camera_codecs' compressed libcaer words.
    LibcaerCmp,
    /// Early Prophesee ROS driver: one u64 per event.
    Mono,
    /// Early Prophesee ROS driver: one u64 per trigger.
    Trigger,
    /// The events of a ROS 1 `dvs_msgs/EventArray` or `prophesee_event_msgs/EventArray`:
    /// 13-byte records (not an `EventPacket` encoding; our bag reader names it so).
    EventArray,
}

impl Encoding {
    /// Every encoding, in the order they are documented.
    pub const ALL: [Encoding; 8] = [
        Encoding::Evt3,
        Encoding::Evt2,
        Encoding::Evt21,
        Encoding::Libcaer,
        Encoding::LibcaerCmp,
        Encoding::Mono,
        Encoding::Trigger,
        Encoding::EventArray,
    ];

    /// The name as written in `EventPacket.encoding` (lower case).
    pub fn name(self) -> &'static str {
        match self {
            Encoding::Evt3 => "evt3",
            Encoding::Evt2 => "evt2",
            Encoding::Evt21 => "evt21",
            Encoding::Libcaer => "libcaer",
            Encoding::LibcaerCmp => "libcaer_cmp",
            Encoding::Mono => "mono",
            Encoding::Trigger => "trigger",
            Encoding::EventArray => "event_array",
        }
    }

    /// Parses an `EventPacket.encoding` string (case-insensitive).
    pub fn parse(s: &str) -> Option<Encoding> {
        let lower = s.trim().to_ascii_lowercase();
        Encoding::ALL.into_iter().find(|e| e.name() == lower)
    }
}

/// A decoder could not be made.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DecoderError {
    /// The encoding name is not one sdevo knows.
    UnknownEncoding(String),
    /// The encoding is known but sdevo has no decoder for it yet.
    Unsupported(Encoding),
}

impl std::fmt::Display for DecoderError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DecoderError::UnknownEncoding(s) => {
                let known: Vec<_> = Encoding::ALL.iter().map(|e| e.name()).collect();
                write!(
                    f,
                    "unknown event encoding {s:?} (known: {})",
                    known.join(", ")
                )
            }
            DecoderError::Unsupported(e) => {
                write!(
                    f,
                    "no decoder for event encoding {:?} in this build",
                    e.name()
                )
            }
        }
    }
}

impl std::error::Error for DecoderError {}

/// The whole `loop_us` periods in a packet's `time_base` (ns), in µs: what our encoders remove
/// from the camera's short counter and store there, so our decoders can restore absolute time.
pub(crate) fn whole_loops_us(time_base_ns: u64, loop_us: i64) -> i64 {
    let us = (time_base_ns / 1000) as i64;
    us - us.rem_euclid(loop_us)
}

/// The seam every wire-format decoder fits: a sans-io state machine.
pub trait Decoder: Send {
    /// Starts a new packet (a ROS message) whose producer stamped `time_base_ns`. Streaming
    /// sources (USB, `.raw` files) never call it. Encodings whose time is fully in the words
    /// (EVT 3.0) use it only to restore the upper time bits written by our own recorder.
    fn begin_packet(&mut self, time_base_ns: u64);

    /// Decodes from `bytes`, appending complete events to `out` without growing it past its
    /// capacity, and raises `out.watermark` to the decoded time. Returns how many bytes were
    /// consumed; the caller passes the rest again once `out` has been emptied. A partial word at
    /// the end is consumed and kept inside the decoder.
    fn decode(&mut self, bytes: &[u8], out: &mut EventBatch) -> usize;

    /// Words or records skipped as corrupt since the decoder was made.
    fn errors(&self) -> u64;
}

/// A decoder for `encoding`, for a sensor of `width × height` pixels (events outside it are
/// counted as errors and dropped). EVT 2.1 gets the plain little-endian byte order; use
/// [`evt21::Evt21Decoder::new`] (or [`raw::RawHeader::decoder`]) to pick `legacy`.
pub fn decoder_for(
    encoding: Encoding,
    width: u16,
    height: u16,
) -> Result<Box<dyn Decoder>, DecoderError> {
    match encoding {
        Encoding::Evt3 => Ok(Box::new(evt3::Evt3Decoder::new(width, height))),
        Encoding::Evt2 => Ok(Box::new(evt2::Evt2Decoder::new(width, height))),
        // A packet's encoding string carries no byte order: OpenEB's default for a format
        // without an `endianness` option is the plain little-endian u64.
        Encoding::Evt21 => Ok(Box::new(evt21::Evt21Decoder::new(
            width,
            height,
            evt21::Evt21Endianness::Little,
        ))),
        Encoding::Libcaer => Ok(Box::new(libcaer::LibcaerDecoder::new(width, height))),
        Encoding::LibcaerCmp => Ok(Box::new(libcaer_cmp::LibcaerCmpDecoder::new(width, height))),
        Encoding::Mono => Ok(Box::new(legacy::RecordDecoder::new(
            legacy::RecordKind::Mono,
            width,
            height,
        ))),
        Encoding::Trigger => Ok(Box::new(legacy::RecordDecoder::new(
            legacy::RecordKind::Trigger,
            width,
            height,
        ))),
        Encoding::EventArray => Ok(Box::new(legacy::RecordDecoder::new(
            legacy::RecordKind::EventArray,
            width,
            height,
        ))),
    }
}

/// A decoder for an encoding name as found in a message.
pub fn decoder_for_name(
    name: &str,
    width: u16,
    height: u16,
) -> Result<Box<dyn Decoder>, DecoderError> {
    let enc =
        Encoding::parse(name).ok_or_else(|| DecoderError::UnknownEncoding(name.to_string()))?;
    decoder_for(enc, width, height)
}

#[cfg(test)]
mod tests {
    use super::*;
    use events::{CameraId, Event, Polarity};

    fn decode(name: &str, bytes: &[u8]) -> Vec<Event> {
        let mut d = decoder_for_name(name, 1280, 720).expect("registered");
        let mut b = EventBatch::with_capacity(CameraId::Left, 64);
        assert_eq!(d.decode(bytes, &mut b), bytes.len());
        b.events
    }

    #[test]
    fn prophesee_encodings_are_registered() {
        let evt2 = [
            0x23, 0x01, 0x00, 0x80, 0xC8, 0x20, 0x43, 0x11, // TIME_HIGH, CD ON (100, 200)
        ];
        assert_eq!(
            decode("evt2", &evt2),
            vec![Event::new(18_629, 100, 200, Polarity::On)]
        );
        let evt21_plain = [
            0x00, 0x00, 0x00, 0x00, 0x23, 0x01, 0x00, 0x80, 0x03, 0x00, 0x00, 0x80, 0x0A, 0x00,
            0x41, 0x11,
        ];
        assert_eq!(decode("EVT21", &evt21_plain).len(), 3);
        for e in Encoding::ALL {
            assert!(decoder_for(e, 0, 0).is_ok(), "{e:?}");
            assert_eq!(Encoding::parse(e.name()), Some(e));
        }
        assert!(matches!(
            decoder_for_name("evt4", 0, 0),
            Err(DecoderError::UnknownEncoding(_))
        ));
    }
}

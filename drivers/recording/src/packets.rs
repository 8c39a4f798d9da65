//! Turning stored messages into events: one decoder state per event topic.

use events::EventBatch;
use formats::Decoder;

use crate::read::{Serialization, TopicInfo};
use crate::ros2::{
    EventPacket, event_array_from_ros1, event_packet_from_ros1, is_event_array_type,
};

/// Parses a stored `EventPacket` message according to its topic's serialisation (a ROS 1
/// EventArray becomes a packet of encoding `event_array`).
pub fn parse_packet<'a>(topic: &TopicInfo, data: &'a [u8]) -> Result<EventPacket<'a>, String> {
    if is_event_array_type(&topic.type_name) {
        return match topic.serialization {
            Serialization::Ros1 => event_array_from_ros1(data).map_err(|e| e.to_string()),
            _ => Err("EventArray messages are read from ROS 1 bags only".to_string()),
        };
    }
    match topic.serialization {
        Serialization::Cdr => EventPacket::from_cdr(data).map_err(|e| e.to_string()),
        Serialization::Ros1 => event_packet_from_ros1(data).map_err(|e| e.to_string()),
        Serialization::Other => Err("message encoding is neither cdr nor ros1".to_string()),
    }
}

/// Decodes the packets of one topic in order, keeping the decoder state across messages and
/// noticing sequence gaps.
pub struct PacketDecoder {
    decoder: Box<dyn Decoder>,
    encoding: String,
    last_seq: Option<u64>,
    /// Packets whose `seq` did not follow the previous one.
    pub gaps: u64,
}

impl PacketDecoder {
    /// A decoder for packets of `encoding` from a `width × height` sensor.
    pub fn new(
        encoding: &str,
        width: u16,
        height: u16,
    ) -> Result<PacketDecoder, formats::DecoderError> {
        Ok(PacketDecoder {
            decoder: formats::decoder_for_name(encoding, width, height)?,
            encoding: encoding.to_string(),
            last_seq: None,
            gaps: 0,
        })
    }

    /// Starts a packet: checks its encoding and sequence number. Returns `true` if packets were
    /// lost before it.
    pub fn begin(&mut self, packet: &EventPacket<'_>) -> Result<bool, String> {
        if !packet.encoding.eq_ignore_ascii_case(&self.encoding) {
            return Err(format!(
                "encoding changed from {:?} to {:?}",
                self.encoding, packet.encoding
            ));
        }
        let gap = self
            .last_seq
            .is_some_and(|s| packet.seq != s.wrapping_add(1));
        if gap {
            self.gaps += 1;
        }
        self.last_seq = Some(packet.seq);
        self.decoder.begin_packet(packet.time_base);
        Ok(gap)
    }

    /// Decodes payload bytes into `out`; see [`formats::Decoder::decode`].
    pub fn decode(&mut self, bytes: &[u8], out: &mut EventBatch) -> usize {
        self.decoder.decode(bytes, out)
    }

    /// Corrupt words skipped so far.
    pub fn errors(&self) -> u64 {
        self.decoder.errors()
    }
}

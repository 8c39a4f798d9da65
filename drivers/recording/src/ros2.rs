//! The ROS 2 messages sdevo reads and writes, their CDR layout and their schema texts
//! (firmware-notes/ros-event-packets.md).

use events::{HostTime, Pose};

use crate::cdr::{CdrError, CdrReader, CdrWriter};

/// rosbag2 name of the event packet type.
pub const EVENT_PACKET: &str = "event_camera_msgs/msg/EventPacket";
/// rosbag2 name of the stamped pose type.
pub const POSE_STAMPED: &str = "geometry_msgs/msg/PoseStamped";

const SEP: &str =
    "================================================================================";

/// `ros2msg` schema text of `event_camera_msgs/msg/EventPacket` with its dependencies.
pub fn event_packet_schema() -> String {
    format!(
        "std_msgs/Header header\nuint32 height\nuint32 width\nuint64 seq\nuint64 time_base\nstring encoding\nbool is_bigendian\nuint8[] events\n\
         {SEP}\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n\
         {SEP}\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
    )
}

/// `ros2msg` schema text of `geometry_msgs/msg/PoseStamped` with its dependencies.
pub fn pose_stamped_schema() -> String {
    format!(
        "std_msgs/Header header\ngeometry_msgs/Pose pose\n\
         {SEP}\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n\
         {SEP}\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n\
         {SEP}\nMSG: geometry_msgs/Pose\nPoint position\nQuaternion orientation\n\
         {SEP}\nMSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n\
         {SEP}\nMSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
    )
}

/// The top-level fields of `EventPacket` in order, with types as `ros2msg` writes them.
const EVENT_PACKET_FIELDS: [(&str, &str); 8] = [
    ("std_msgs/Header", "header"),
    ("uint32", "height"),
    ("uint32", "width"),
    ("uint64", "seq"),
    ("uint64", "time_base"),
    ("string", "encoding"),
    ("bool", "is_bigendian"),
    ("uint8[]", "events"),
];

/// A schema that does not have the field layout sdevo decodes.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("schema {name:?} ({encoding}) has fields [{found}], expected [{expected}]")]
pub struct SchemaMismatch {
    /// Schema name.
    pub name: String,
    /// Schema encoding.
    pub encoding: String,
    /// What the schema declares.
    pub found: String,
    /// What sdevo decodes.
    pub expected: String,
}

/// Checks that an `EventPacket` schema (`ros2msg` or `ros2idl` text) declares the field layout
/// sdevo decodes, so a changed message definition is reported instead of misread.
pub fn check_event_packet_schema(
    name: &str,
    encoding: &str,
    text: &str,
) -> Result<(), SchemaMismatch> {
    let fields = match encoding {
        "ros2msg" | "ros1msg" => msg_fields(text),
        "ros2idl" => idl_fields(text, "EventPacket"),
        _ => Vec::new(),
    };
    let norm: Vec<(String, String)> = fields
        .into_iter()
        .map(|(t, n)| (normalise_type(&t), n))
        .collect();
    if is_event_array_type(name) {
        let want = ["std_msgs/Header header", "uint32 height", "uint32 width"];
        let ok = norm.len() == 4
            && norm
                .iter()
                .zip(want)
                .all(|((t, n), w)| format!("{t} {n}") == w)
            && norm[3].0.ends_with("Event[]")
            && norm[3].1 == "events";
        if ok || fields_empty(&norm) {
            return Ok(());
        }
        return Err(SchemaMismatch {
            name: name.to_string(),
            encoding: encoding.to_string(),
            found: norm
                .iter()
                .map(|(t, n)| format!("{t} {n}"))
                .collect::<Vec<_>>()
                .join(", "),
            expected: "std_msgs/Header header, uint32 height, uint32 width, Event[] events"
                .to_string(),
        });
    }
    let ok = norm.len() == EVENT_PACKET_FIELDS.len()
        && norm
            .iter()
            .zip(EVENT_PACKET_FIELDS)
            .all(|((t, n), (et, en))| t == et && n == en);
    if ok {
        return Ok(());
    }
    let show = |v: Vec<String>| v.join(", ");
    Err(SchemaMismatch {
        name: name.to_string(),
        encoding: encoding.to_string(),
        found: show(norm.iter().map(|(t, n)| format!("{t} {n}")).collect()),
        expected: show(
            EVENT_PACKET_FIELDS
                .iter()
                .map(|(t, n)| format!("{t} {n}"))
                .collect(),
        ),
    })
}

/// An unknown schema encoding gives no fields: nothing to check.
fn fields_empty(norm: &[(String, String)]) -> bool {
    norm.is_empty()
}

fn normalise_type(t: &str) -> String {
    let t = t.replace("::msg::", "/").replace("::", "/");
    let t = match t.as_str() {
        "Header" => "std_msgs/Header".to_string(),
        "boolean" => "bool".to_string(),
        "octet" => "uint8".to_string(),
        _ => t,
    };
    match t
        .strip_prefix("sequence<")
        .and_then(|s| s.strip_suffix('>'))
    {
        Some(inner) => format!("{}[]", normalise_type(inner)),
        None => t,
    }
}

/// Fields of the first (top-level) section of a `.msg`-style schema.
fn msg_fields(text: &str) -> Vec<(String, String)> {
    text.lines()
        .take_while(|l| !l.starts_with("===="))
        .map(|l| l.split('#').next().unwrap_or("").trim())
        .filter(|l| !l.is_empty() && !l.contains('='))
        .filter_map(|l| {
            let mut it = l.split_whitespace();
            Some((it.next()?.to_string(), it.next()?.to_string()))
        })
        .collect()
}

/// Member declarations of `struct NAME { … };` in IDL text, annotations removed.
fn idl_fields(text: &str, name: &str) -> Vec<(String, String)> {
    let Some(start) = text.find(&format!("struct {name}")) else {
        return Vec::new();
    };
    let Some(open) = text[start..].find('{') else {
        return Vec::new();
    };
    let body = &text[start + open + 1..];
    // Drop annotations `@name (…)` (which may span lines and contain quoted text) and stop at
    // the closing brace of the struct.
    let mut clean = String::new();
    let mut chars = body.chars().peekable();
    let (mut depth, mut in_str) = (0usize, false);
    while let Some(c) = chars.next() {
        if in_str {
            if c == '\\' {
                chars.next();
            } else if c == '"' {
                in_str = false;
            }
            continue;
        }
        match c {
            '"' if depth > 0 => in_str = true,
            '@' => {
                while chars
                    .peek()
                    .is_some_and(|c| c.is_alphanumeric() || *c == '_')
                {
                    chars.next();
                }
            }
            '(' => depth += 1,
            ')' => depth = depth.saturating_sub(1),
            '}' if depth == 0 => break,
            _ if depth > 0 => {}
            _ => clean.push(c),
        }
    }
    clean
        .split(';')
        .map(str::trim)
        .filter(|d| !d.is_empty())
        .filter_map(|d| {
            let (ty, name) = d.rsplit_once(char::is_whitespace)?;
            Some((
                ty.split_whitespace().collect::<Vec<_>>().join(" "),
                name.trim().to_string(),
            ))
        })
        .collect()
}

/// A borrowed view of one `EventPacket`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct EventPacket<'a> {
    /// `header.stamp`: host time of the first data in the packet.
    pub stamp: HostTime,
    /// `header.frame_id`.
    pub frame_id: &'a str,
    /// Sensor height.
    pub height: u32,
    /// Sensor width.
    pub width: u32,
    /// Message sequence number (to detect loss).
    pub seq: u64,
    /// Encoding-dependent time base, ns.
    pub time_base: u64,
    /// Encoding name.
    pub encoding: &'a str,
    /// Byte order of the producer.
    pub is_bigendian: bool,
    /// Packed event bytes.
    pub events: &'a [u8],
}

impl<'a> EventPacket<'a> {
    /// Decodes ROS 2 CDR.
    pub fn from_cdr(buf: &'a [u8]) -> Result<EventPacket<'a>, CdrError> {
        let mut r = CdrReader::new(buf)?;
        let sec = r.i32("header.stamp.sec")?;
        let nanosec = r.u32("header.stamp.nanosec")?;
        Ok(EventPacket {
            stamp: HostTime::from_ros(sec, nanosec),
            frame_id: r.string("header.frame_id")?,
            height: r.u32("height")?,
            width: r.u32("width")?,
            seq: r.u64("seq")?,
            time_base: r.u64("time_base")?,
            encoding: r.string("encoding")?,
            is_bigendian: r.u8("is_bigendian")? != 0,
            events: r.bytes("events")?,
        })
    }

    /// Encodes as ROS 2 CDR into `out` (cleared first).
    pub fn to_cdr(&self, out: &mut Vec<u8>) {
        let mut w = CdrWriter::new(out);
        let (sec, ns) = self.stamp.to_ros();
        w.i32(sec);
        w.u32(ns);
        w.string(self.frame_id);
        w.u32(self.height);
        w.u32(self.width);
        w.u64(self.seq);
        w.u64(self.time_base);
        w.string(self.encoding);
        w.u8(self.is_bigendian as u8);
        w.bytes(self.events);
    }
}

/// `geometry_msgs/msg/PoseStamped` with sdevo's stamp convention: `header.stamp` holds the
/// left camera's sensor time (µs → ROS time), so trajectories line up with the events.
#[derive(Clone, Debug, PartialEq)]
pub struct PoseStampedMsg {
    /// Sensor time in µs.
    pub t_us: i64,
    /// `header.frame_id` (the parent frame, `world`).
    pub frame_id: String,
    /// `world_from_cam_left`.
    pub pose: Pose,
}

impl PoseStampedMsg {
    /// Decodes ROS 2 CDR.
    pub fn from_cdr(buf: &[u8]) -> Result<PoseStampedMsg, CdrError> {
        let mut r = CdrReader::new(buf)?;
        let sec = r.i32("header.stamp.sec")? as i64;
        let ns = r.u32("header.stamp.nanosec")? as i64;
        let frame_id = r.string("header.frame_id")?.to_string();
        let mut f = [0.0; 7];
        for (v, name) in f.iter_mut().zip(["x", "y", "z", "qx", "qy", "qz", "qw"]) {
            *v = r.f64(name)?;
        }
        Ok(PoseStampedMsg {
            t_us: sec * 1_000_000 + ns / 1000,
            frame_id,
            pose: Pose {
                translation: [f[0], f[1], f[2]],
                rotation_xyzw: [f[3], f[4], f[5], f[6]],
            },
        })
    }

    /// Encodes as ROS 2 CDR into `out` (cleared first). Times before 0 are written as 0.
    pub fn to_cdr(&self, out: &mut Vec<u8>) {
        let mut w = CdrWriter::new(out);
        let t = self.t_us.max(0);
        w.i32((t / 1_000_000).min(i32::MAX as i64) as i32);
        w.u32(((t % 1_000_000) * 1000) as u32);
        w.string(&self.frame_id);
        for v in self.pose.translation.iter().chain(&self.pose.rotation_xyzw) {
            w.f64(*v);
        }
    }
}

/// Decodes a ROS 1-serialised `event_camera_msgs/EventPacket` (no alignment; the ROS 1
/// header has a `uint32 seq` before the stamp, and strings carry no NUL).
pub fn event_packet_from_ros1(buf: &[u8]) -> Result<EventPacket<'_>, CdrError> {
    let mut pos = 0usize;
    let mut take = |n: usize, field: &'static str| -> Result<&[u8], CdrError> {
        let end = pos
            .checked_add(n)
            .filter(|&e| e <= buf.len())
            .ok_or(CdrError::Truncated {
                field,
                at: buf.len(),
            })?;
        let s = &buf[pos..end];
        pos = end;
        Ok(s)
    };
    let u32_at = |b: &[u8]| u32::from_le_bytes([b[0], b[1], b[2], b[3]]);
    let _header_seq = take(4, "header.seq")?;
    let sec = u32_at(take(4, "header.stamp.secs")?);
    let nsec = u32_at(take(4, "header.stamp.nsecs")?);
    let n = u32_at(take(4, "header.frame_id")?) as usize;
    let frame_id = std::str::from_utf8(take(n, "header.frame_id")?)
        .map_err(|_| CdrError::BadString("header.frame_id"))?;
    let height = u32_at(take(4, "height")?);
    let width = u32_at(take(4, "width")?);
    let u64_at = |b: &[u8]| u64::from_le_bytes(b.try_into().unwrap_or([0; 8]));
    let seq = u64_at(take(8, "seq")?);
    let time_base = u64_at(take(8, "time_base")?);
    let n = u32_at(take(4, "encoding")?) as usize;
    let encoding =
        std::str::from_utf8(take(n, "encoding")?).map_err(|_| CdrError::BadString("encoding"))?;
    let is_bigendian = take(1, "is_bigendian")?[0] != 0;
    let n = u32_at(take(4, "events")?) as usize;
    let events = take(n, "events")?;
    Ok(EventPacket {
        stamp: HostTime(sec as u64 * 1_000_000_000 + nsec as u64),
        frame_id,
        height,
        width,
        seq,
        time_base,
        encoding,
        is_bigendian,
        events,
    })
}

/// Whether a stored type name is an event message sdevo decodes: an `event_camera_msgs`
/// EventPacket (ROS 1 or ROS 2 naming) or a ROS 1 EventArray ([`is_event_array_type`]).
pub fn is_event_packet_type(type_name: &str) -> bool {
    matches!(
        type_name,
        "event_camera_msgs/msg/EventPacket" | "event_camera_msgs/EventPacket"
    ) || is_event_array_type(type_name)
}

/// Whether a stored type name is a ROS 1 `dvs_msgs/EventArray` or
/// `prophesee_event_msgs/EventArray` (the same layout).
pub fn is_event_array_type(type_name: &str) -> bool {
    matches!(
        type_name,
        "dvs_msgs/EventArray" | "prophesee_event_msgs/EventArray"
    )
}

/// Decodes a ROS 1 `dvs_msgs/EventArray` (or `prophesee_event_msgs/EventArray`) as a packet of
/// encoding `event_array`: `seq` is the header's, `time_base` 0 (every event carries its own
/// absolute time), `events` the 13-byte records ([`formats::legacy`]).
pub fn event_array_from_ros1(buf: &[u8]) -> Result<EventPacket<'_>, CdrError> {
    let mut pos = 0usize;
    let mut take = |n: usize, field: &'static str| -> Result<&[u8], CdrError> {
        let end = pos
            .checked_add(n)
            .filter(|&e| e <= buf.len())
            .ok_or(CdrError::Truncated {
                field,
                at: buf.len(),
            })?;
        let s = &buf[pos..end];
        pos = end;
        Ok(s)
    };
    let u32_at = |b: &[u8]| u32::from_le_bytes([b[0], b[1], b[2], b[3]]);
    let seq = u32_at(take(4, "header.seq")?);
    let sec = u32_at(take(4, "header.stamp.secs")?);
    let nsec = u32_at(take(4, "header.stamp.nsecs")?);
    let n = u32_at(take(4, "header.frame_id")?) as usize;
    let frame_id = std::str::from_utf8(take(n, "header.frame_id")?)
        .map_err(|_| CdrError::BadString("header.frame_id"))?;
    let height = u32_at(take(4, "height")?);
    let width = u32_at(take(4, "width")?);
    let n = u32_at(take(4, "events")?) as usize;
    let bytes = n
        .checked_mul(formats::legacy::EVENT_ARRAY_RECORD)
        .ok_or(CdrError::Truncated {
            field: "events",
            at: buf.len(),
        })?;
    let events = take(bytes, "events")?;
    Ok(EventPacket {
        stamp: HostTime(sec as u64 * 1_000_000_000 + nsec as u64),
        frame_id,
        height,
        width,
        seq: seq as u64,
        time_base: 0,
        encoding: formats::Encoding::EventArray.name(),
        is_bigendian: false,
        events,
    })
}

/// Whether a stored type name is a `geometry_msgs` PoseStamped.
pub fn is_pose_stamped_type(type_name: &str) -> bool {
    matches!(
        type_name,
        "geometry_msgs/msg/PoseStamped" | "geometry_msgs/PoseStamped"
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn event_packet_cdr_round_trip() {
        let p = EventPacket {
            stamp: HostTime(1_744_227_144_744_197_147),
            frame_id: "cam0",
            height: 480,
            width: 640,
            seq: 7,
            time_base: 123,
            encoding: "evt3",
            is_bigendian: false,
            events: &[1, 2, 3, 4, 5],
        };
        let mut buf = Vec::new();
        p.to_cdr(&mut buf);
        assert_eq!(EventPacket::from_cdr(&buf).expect("valid"), p);
        for cut in 0..buf.len() {
            assert!(
                EventPacket::from_cdr(&buf[..cut]).is_err(),
                "truncated at {cut} must fail"
            );
        }
    }

    #[test]
    fn our_schema_is_accepted_and_a_changed_one_is_not() {
        check_event_packet_schema(EVENT_PACKET, "ros2msg", &event_packet_schema())
            .expect("own schema");
        let changed = event_packet_schema().replace("uint64 seq", "uint32 seq");
        let err =
            check_event_packet_schema(EVENT_PACKET, "ros2msg", &changed).expect_err("changed");
        assert!(err.to_string().contains("uint32 seq"), "{err}");
    }

    #[test]
    fn idl_schema_fields_are_extracted() {
        let idl = r#"module event_camera_msgs {
  module msg {
    @verbatim (language="comment", text=
      "This message; contains a packet")
    struct EventPacket {
      @verbatim (language="comment", text=
        "standard ROS header")
      std_msgs::msg::Header header;
      uint32 height;
      uint32 width;
      uint64 seq;
      uint64 time_base;
      string encoding;
      boolean is_bigendian;
      sequence<uint8> events;
    };
  };
};"#;
        check_event_packet_schema(EVENT_PACKET, "ros2idl", idl).expect("idl layout");
    }
}

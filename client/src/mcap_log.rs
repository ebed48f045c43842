//! Sensor frames in an [MCAP](https://mcap.dev) file: what `pinpoint simulate --via mcap:OUT`
//! writes and `pinpoint publish FILE.mcap` reads back. Foxglove Studio opens these files.
//!
//! Layout: one schema, `pinpoint.v1.SensorFrame` with encoding `protobuf` and the encoded
//! `FileDescriptorSet` of every Pinpoint `.proto` file as its data (so a viewer can decode the
//! messages without the `.proto` files); one channel per sensor, topic `/pinpoint/v1/<sensor_id>`,
//! message encoding `protobuf`, metadata `{"kind": <frame kind>}` (`imu`, `doppler`, ...); each
//! message is one protobuf-encoded `pinpoint.v1.SensorFrame` whose `log_time` and `publish_time`
//! are the frame's mission time (`header.t_ns`) and whose `sequence` is `header.seq` (saturated to
//! `u32::MAX`). Chunks are not compressed. The same frames give byte-identical files.
//!
//! Other messages may share the file on their own channels: Pinpoint outputs
//! ([`McapLog::write_message`]) and Foxglove-schema views ([`McapLog::write_foxglove`], see
//! [`crate::mcap_foxglove`]); [`read_frames`] skips them.

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use mcap::records::MessageHeader;
use pinpoint_proto::convert::wire::wire_header;
use pinpoint_proto::v1;
use pinpoint_proto::v1::sensor_frame::Frame as Wire;
use prost::Message as _;

/// The schema name of every message this module writes and reads.
pub const SCHEMA_NAME: &str = "pinpoint.v1.SensorFrame";
/// The schema and message encoding.
pub const ENCODING: &str = "protobuf";
/// Topics are this prefix followed by the sensor id.
pub const TOPIC_PREFIX: &str = "/pinpoint/v1/";

/// The topic of a sensor's channel.
pub fn topic(sensor_id: &str) -> String {
    format!("{TOPIC_PREFIX}{sensor_id}")
}

/// The kind of a frame, as its `oneof` field is named (`imu`, `doppler`, `altimeter`,
/// `star_tracker`, `sun_sensor`, `lidar`, `camera`, `nav_fix`), or `None` for an empty frame.
pub fn frame_kind(frame: &v1::SensorFrame) -> Option<&'static str> {
    Some(match frame.frame.as_ref()? {
        Wire::Imu(_) => "imu",
        Wire::Doppler(_) => "doppler",
        Wire::Altimeter(_) => "altimeter",
        Wire::StarTracker(_) => "star_tracker",
        Wire::SunSensor(_) => "sun_sensor",
        Wire::Lidar(_) => "lidar",
        Wire::Camera(_) => "camera",
        Wire::NavFix(_) => "nav_fix",
    })
}

/// Whether `bytes` start like an MCAP file.
pub fn is_mcap(bytes: &[u8]) -> bool {
    bytes.starts_with(mcap::MAGIC)
}

/// Why an MCAP log could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum McapLogError {
    #[error("frame {index} is empty (no sensor kind set), so it has no MCAP channel")]
    EmptyFrame { index: u64 },
    #[error("frame {index} ({kind}) has no header, so no sensor id to name its MCAP channel after")]
    NoHeader { index: u64, kind: &'static str },
    #[error("cannot write the MCAP file: {0}")]
    Io(#[source] std::io::Error),
    #[error("the message for {topic} has no schema")]
    NoSchema { topic: String },
    #[error("cannot encode the message for {topic}: {message}")]
    Encode { topic: String, message: String },
    #[error("cannot write the MCAP file: {0}")]
    Write(#[source] mcap::McapError),
    #[error("not an MCAP file: it does not start with the MCAP magic bytes")]
    NotMcap,
    #[error("damaged or truncated MCAP file, after {messages} good message(s): {source}")]
    Corrupt {
        messages: usize,
        #[source]
        source: mcap::McapError,
    },
    #[error(
        "MCAP message {index} on {topic}: the channel has schema {SCHEMA_NAME} but message \
         encoding {encoding:?}, expected {ENCODING:?}"
    )]
    WrongEncoding {
        index: usize,
        topic: String,
        encoding: String,
    },
    #[error("MCAP message {index} on {topic}: not a {SCHEMA_NAME}: {source}")]
    Decode {
        index: usize,
        topic: String,
        #[source]
        source: prost::DecodeError,
    },
}

fn write_error(e: mcap::McapError) -> McapLogError {
    match e {
        // The crate's own message hides the cause.
        mcap::McapError::Io(io) => McapLogError::Io(io),
        other => McapLogError::Write(other),
    }
}

/// Anything an MCAP file can be written to: it must seek, to write the summary at the end.
pub trait WriteSeek: Write + Seek {}
impl<T: Write + Seek + ?Sized> WriteSeek for T {}

/// Records sensor frames into an MCAP file. Call [`McapLog::finish`] at the end: without it the
/// file has no summary and footer (dropping the log writes them too, but loses any error).
pub struct McapLog<W: Write + Seek = Box<dyn WriteSeek>> {
    writer: mcap::Writer<W>,
    schema_id: u16,
    /// Channel ids by (sensor id, kind).
    channels: BTreeMap<(String, &'static str), u16>,
    /// Schema ids of other message types, by full name, and their channels by topic.
    other_schemas: BTreeMap<String, u16>,
    other_channels: BTreeMap<String, u16>,
    frames: u64,
}

impl<W: Write + Seek> std::fmt::Debug for McapLog<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapLog")
            .field("channels", &self.channels)
            .field("frames", &self.frames)
            .finish_non_exhaustive()
    }
}

impl McapLog<std::io::BufWriter<std::fs::File>> {
    /// Creates (or truncates) the file at `path` and starts a log in it.
    pub fn create(path: &std::path::Path) -> Result<Self, McapLogError> {
        let file = std::fs::File::create(path).map_err(McapLogError::Io)?;
        Self::new(std::io::BufWriter::new(file))
    }
}

impl<W: Write + Seek> McapLog<W> {
    /// Starts a log: writes the MCAP header and the schema.
    pub fn new(w: W) -> Result<Self, McapLogError> {
        let options = mcap::WriteOptions::new()
            .compression(None)
            .library(concat!("pinpoint/", env!("CARGO_PKG_VERSION")));
        let mut writer = options.create(w).map_err(write_error)?;
        let schema_id = writer
            .add_schema(SCHEMA_NAME, ENCODING, pinpoint_proto::FILE_DESCRIPTOR_SET)
            .map_err(write_error)?;
        Ok(Self {
            writer,
            schema_id,
            channels: BTreeMap::new(),
            other_schemas: BTreeMap::new(),
            other_channels: BTreeMap::new(),
            frames: 0,
        })
    }

    /// Frames written so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Appends one frame to its sensor's channel (added on the sensor's first frame). A frame
    /// with no kind or no header is refused: its sensor id names the channel.
    pub fn write(&mut self, frame: &v1::SensorFrame) -> Result<(), McapLogError> {
        let index = self.frames;
        let kind = frame_kind(frame).ok_or(McapLogError::EmptyFrame { index })?;
        let header = wire_header(frame).ok_or(McapLogError::NoHeader { index, kind })?;
        let key = (header.sensor_id.clone(), kind);
        let channel_id = match self.channels.get(&key) {
            Some(&id) => id,
            None => {
                let metadata = BTreeMap::from([("kind".to_owned(), kind.to_owned())]);
                let id = self
                    .writer
                    .add_channel(
                        self.schema_id,
                        &topic(&header.sensor_id),
                        ENCODING,
                        &metadata,
                    )
                    .map_err(write_error)?;
                self.channels.insert(key, id);
                id
            }
        };
        let data = frame.encode_to_vec();
        self.writer
            .write_to_known_channel(
                &MessageHeader {
                    channel_id,
                    sequence: u32::try_from(header.seq).unwrap_or(u32::MAX),
                    log_time: header.t_ns,
                    publish_time: header.t_ns,
                },
                &data,
            )
            .map_err(write_error)?;
        self.frames += 1;
        Ok(())
    }

    /// Appends one protobuf message of another Pinpoint type (`schema_name`, e.g.
    /// `pinpoint.v1.LanderState`) on `topic`, logged at `t_ns`. The schema (the same embedded
    /// `FileDescriptorSet`) and the channel are added on first use. [`read_frames`] skips these.
    pub fn write_message(
        &mut self,
        topic: &str,
        schema_name: &str,
        data: &[u8],
        t_ns: u64,
    ) -> Result<(), McapLogError> {
        self.write_with_schema(
            topic,
            schema_name,
            pinpoint_proto::FILE_DESCRIPTOR_SET,
            data,
            t_ns,
        )
    }

    /// Appends one message of a Foxglove schema (`foxglove::messages::RawImage`, `Grid`, ...) on
    /// `topic`, logged at `t_ns`, protobuf-encoded with the schema the crate ships (named
    /// `foxglove.RawImage`, ...). Schema and channel are added on first use; [`read_frames`]
    /// skips these (see `crate::mcap_foxglove`).
    pub fn write_foxglove<M: foxglove::Encode>(
        &mut self,
        topic: &str,
        message: &M,
        t_ns: u64,
    ) -> Result<(), McapLogError> {
        let schema = M::get_schema().ok_or(McapLogError::NoSchema {
            topic: topic.to_owned(),
        })?;
        let mut data = Vec::with_capacity(message.encoded_len().unwrap_or(0));
        message
            .encode(&mut data)
            .map_err(|e| McapLogError::Encode {
                topic: topic.to_owned(),
                message: e.to_string(),
            })?;
        self.write_with_schema(topic, &schema.name, &schema.data, &data, t_ns)
    }

    fn write_with_schema(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema_data: &[u8],
        data: &[u8],
        t_ns: u64,
    ) -> Result<(), McapLogError> {
        let schema_id = match self.other_schemas.get(schema_name) {
            Some(&id) => id,
            None => {
                let id = self
                    .writer
                    .add_schema(schema_name, ENCODING, schema_data)
                    .map_err(write_error)?;
                self.other_schemas.insert(schema_name.to_owned(), id);
                id
            }
        };
        let channel_id = match self.other_channels.get(topic) {
            Some(&id) => id,
            None => {
                let id = self
                    .writer
                    .add_channel(schema_id, topic, ENCODING, &BTreeMap::new())
                    .map_err(write_error)?;
                self.other_channels.insert(topic.to_owned(), id);
                id
            }
        };
        self.writer
            .write_to_known_channel(
                &MessageHeader {
                    channel_id,
                    sequence: 0,
                    log_time: t_ns,
                    publish_time: t_ns,
                },
                data,
            )
            .map_err(write_error)?;
        Ok(())
    }

    /// Writes the summary, footer and end magic, flushes, and hands back the writer.
    pub fn finish(mut self) -> Result<W, McapLogError> {
        self.writer.finish().map_err(write_error)?;
        let mut w = self.writer.into_inner();
        w.flush().map_err(McapLogError::Io)?;
        Ok(w)
    }
}

/// Every `pinpoint.v1.SensorFrame` in an MCAP file, in file order: the messages on channels
/// whose schema is [`SCHEMA_NAME`] with encoding `protobuf` (messages on other channels are
/// skipped). Every CRC the file carries (chunks, data section, summary) is checked, so a damaged
/// file is an error rather than wrong frames. Errors name the message (its index among all the
/// file's messages) and its topic.
pub fn read_frames(bytes: &[u8]) -> Result<Vec<v1::SensorFrame>, McapLogError> {
    if !is_mcap(bytes) {
        return Err(McapLogError::NotMcap);
    }
    let options = mcap::sans_io::LinearReaderOptions::default()
        // Before a chunk's records are parsed: a damaged chunk header is caught by its CRC.
        .with_prevalidate_chunk_crcs(true)
        .with_validate_data_section_crc(true)
        .with_validate_summary_section_crc(true)
        .with_check_finishes_after_end_magic(true)
        .with_record_length_limit(bytes.len());
    let reader = mcap::io::MessageReader::new_with_options(std::io::Cursor::new(bytes), options);
    let mut frames = Vec::new();
    for (index, message) in reader.enumerate() {
        let message = message.map_err(|source| McapLogError::Corrupt {
            messages: index,
            source,
        })?;
        let channel = &message.channel;
        let ours = channel
            .schema
            .as_ref()
            .is_some_and(|s| s.name == SCHEMA_NAME && s.encoding == ENCODING);
        if !ours {
            continue;
        }
        if channel.message_encoding != ENCODING {
            return Err(McapLogError::WrongEncoding {
                index,
                topic: channel.topic.clone(),
                encoding: channel.message_encoding.clone(),
            });
        }
        let frame = v1::SensorFrame::decode(message.data.as_ref()).map_err(|source| {
            McapLogError::Decode {
                index,
                topic: channel.topic.clone(),
                source,
            }
        })?;
        frames.push(frame);
    }
    Ok(frames)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;

    fn imu(id: &str, t_ns: u64, seq: u64) -> v1::SensorFrame {
        v1::SensorFrame {
            frame: Some(Wire::Imu(v1::ImuFrame {
                header: Some(v1::FrameHeader {
                    t_ns,
                    sensor_id: id.to_owned(),
                    seq,
                }),
                angular_rate_rad_s: Some(v1::Vector3 {
                    x: 0.0,
                    y: 0.0,
                    z: 0.01,
                }),
                specific_force_m_s2: Some(v1::Vector3 {
                    x: 0.0,
                    y: 0.0,
                    z: 1.62,
                }),
            })),
        }
    }

    fn alt(id: &str, t_ns: u64, seq: u64) -> v1::SensorFrame {
        v1::SensorFrame {
            frame: Some(Wire::Altimeter(v1::AltimeterFrame {
                header: Some(v1::FrameHeader {
                    t_ns,
                    sensor_id: id.to_owned(),
                    seq,
                }),
                ..Default::default()
            })),
        }
    }

    fn record(frames: &[v1::SensorFrame]) -> Vec<u8> {
        let mut log = McapLog::new(Cursor::new(Vec::new())).unwrap();
        for f in frames {
            log.write(f).unwrap();
        }
        assert_eq!(log.frames(), frames.len() as u64);
        log.finish().unwrap().into_inner()
    }

    #[test]
    fn frames_read_back_in_order() {
        let frames = vec![
            imu("imu0", 1_000, 1),
            alt("alt0", 1_500, 1),
            imu("imu0", 2_000, 2),
            imu("imu1", 2_000, u64::MAX),
        ];
        let bytes = record(&frames);
        assert!(is_mcap(&bytes));
        assert_eq!(read_frames(&bytes).unwrap(), frames);
    }

    #[test]
    fn one_channel_per_sensor_with_times_and_sequence() {
        let frames = vec![
            imu("imu0", 1_000, 1),
            alt("alt0", 1_500, 7),
            imu("imu0", 2_000, 2),
            imu("imu1", 2_500, u64::MAX),
        ];
        let bytes = record(&frames);
        let messages: Vec<_> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(Result::unwrap)
            .collect();
        assert_eq!(messages.len(), 4);
        let topics: Vec<&str> = messages.iter().map(|m| m.channel.topic.as_str()).collect();
        assert_eq!(
            topics,
            [
                "/pinpoint/v1/imu0",
                "/pinpoint/v1/alt0",
                "/pinpoint/v1/imu0",
                "/pinpoint/v1/imu1"
            ]
        );
        assert_eq!(messages[0].channel.id, messages[2].channel.id);
        assert_ne!(messages[0].channel.id, messages[3].channel.id);
        assert_eq!(messages[1].channel.metadata["kind"], "altimeter");
        assert_eq!(messages[0].channel.metadata["kind"], "imu");
        assert_eq!(messages[0].channel.message_encoding, "protobuf");
        let schema = messages[0].channel.schema.as_ref().unwrap();
        assert_eq!(schema.name, "pinpoint.v1.SensorFrame");
        assert_eq!(schema.encoding, "protobuf");
        assert_eq!(schema.data.as_ref(), pinpoint_proto::FILE_DESCRIPTOR_SET);
        let times: Vec<(u64, u64, u32)> = messages
            .iter()
            .map(|m| (m.log_time, m.publish_time, m.sequence))
            .collect();
        assert_eq!(
            times,
            [
                (1_000, 1_000, 1),
                (1_500, 1_500, 7),
                (2_000, 2_000, 2),
                (2_500, 2_500, u32::MAX)
            ]
        );
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        assert_eq!(summary.channels.len(), 3);
        assert_eq!(summary.schemas.len(), 1);
        assert_eq!(summary.stats.unwrap().message_count, 4);
    }

    #[test]
    fn other_messages_get_their_own_schema_and_channel_and_are_not_frames() {
        let mut log = McapLog::new(Cursor::new(Vec::new())).unwrap();
        log.write(&imu("imu0", 1_000, 1)).unwrap();
        let state = v1::LanderState {
            t_ns: 1_000,
            ..Default::default()
        };
        for t in [1_000, 2_000] {
            log.write_message(
                "/pinpoint/v1/state",
                "pinpoint.v1.LanderState",
                &state.encode_to_vec(),
                t,
            )
            .unwrap();
        }
        let bytes = log.finish().unwrap().into_inner();
        assert_eq!(read_frames(&bytes).unwrap(), vec![imu("imu0", 1_000, 1)]);
        let messages: Vec<_> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(Result::unwrap)
            .collect();
        assert_eq!(messages.len(), 3);
        assert_eq!(messages[1].channel.topic, "/pinpoint/v1/state");
        assert_eq!(messages[1].channel.id, messages[2].channel.id);
        assert_eq!(messages[2].log_time, 2_000);
        let schema = messages[1].channel.schema.as_ref().unwrap();
        assert_eq!(schema.name, "pinpoint.v1.LanderState");
        assert_eq!(schema.encoding, "protobuf");
        assert_eq!(
            v1::LanderState::decode(messages[1].data.as_ref()).unwrap(),
            state
        );
    }

    #[test]
    fn the_same_frames_give_the_same_bytes() {
        let frames = vec![imu("imu0", 1_000, 1), alt("alt0", 1_500, 1)];
        assert_eq!(record(&frames), record(&frames));
    }

    #[test]
    fn an_empty_log_is_a_valid_file() {
        let bytes = record(&[]);
        assert_eq!(read_frames(&bytes).unwrap(), vec![]);
    }

    #[test]
    fn frames_without_a_sensor_id_are_refused() {
        let mut log = McapLog::new(Cursor::new(Vec::new())).unwrap();
        log.write(&imu("imu0", 1, 1)).unwrap();
        let err = log.write(&v1::SensorFrame::default()).unwrap_err();
        assert!(
            matches!(err, McapLogError::EmptyFrame { index: 1 }),
            "{err}"
        );
        let headless = v1::SensorFrame {
            frame: Some(Wire::Imu(v1::ImuFrame::default())),
        };
        let err = log.write(&headless).unwrap_err();
        assert!(
            matches!(
                err,
                McapLogError::NoHeader {
                    index: 1,
                    kind: "imu"
                }
            ),
            "{err}"
        );
        assert!(err.to_string().contains("frame 1 (imu)"), "{err}");
        // The log is still usable.
        let bytes = log.finish().unwrap().into_inner();
        assert_eq!(read_frames(&bytes).unwrap(), vec![imu("imu0", 1, 1)]);
    }

    #[test]
    fn json_lines_are_not_mcap() {
        let err = read_frames(b"{\"imu\":{}}\n").unwrap_err();
        assert!(matches!(err, McapLogError::NotMcap), "{err}");
        assert!(matches!(
            read_frames(b"").unwrap_err(),
            McapLogError::NotMcap
        ));
    }

    #[test]
    fn a_truncated_file_is_corrupt_not_a_panic() {
        let bytes = record(&[imu("imu0", 1, 1), imu("imu0", 2, 2)]);
        for cut in [9, bytes.len() / 2, bytes.len() - 9, bytes.len() - 1] {
            let err = read_frames(&bytes[..cut]).unwrap_err();
            assert!(matches!(err, McapLogError::Corrupt { .. }), "{cut}: {err}");
        }
    }

    #[test]
    fn a_flipped_byte_is_an_error_never_wrong_frames_or_a_panic() {
        let frames = [imu("imu0", 1, 1), alt("alt0", 2, 1), imu("imu0", 3, 2)];
        let bytes = record(&frames);
        let mut unnoticed = Vec::new();
        for i in 0..bytes.len() {
            for flip in [0x01, 0x5a, 0xff] {
                let mut bad = bytes.clone();
                bad[i] ^= flip;
                match read_frames(&bad) {
                    Err(_) => {}
                    Ok(read) => {
                        assert_eq!(read, frames, "byte {i} ^ {flip:#x} changed the frames");
                        unnoticed.push((i, flip));
                    }
                }
            }
        }
        // Only bytes no CRC covers and no reader needs may go unnoticed.
        assert!(unnoticed.len() * 20 < bytes.len(), "{unnoticed:?}");
    }

    /// Writes a file whose one message on our schema is `data`.
    fn raw_file(message_encoding: &str, data: &[u8]) -> Vec<u8> {
        let mut w = mcap::Writer::new(Cursor::new(Vec::new())).unwrap();
        let other = w.add_schema("other.Thing", "jsonschema", b"{}").unwrap();
        let other_channel = w
            .add_channel(other, "/other", "json", &BTreeMap::new())
            .unwrap();
        let ours = w
            .add_schema(SCHEMA_NAME, ENCODING, pinpoint_proto::FILE_DESCRIPTOR_SET)
            .unwrap();
        let channel = w
            .add_channel(
                ours,
                "/pinpoint/v1/imu0",
                message_encoding,
                &BTreeMap::new(),
            )
            .unwrap();
        let header = |channel_id| MessageHeader {
            channel_id,
            sequence: 0,
            log_time: 0,
            publish_time: 0,
        };
        w.write_to_known_channel(&header(other_channel), b"{}")
            .unwrap();
        w.write_to_known_channel(&header(channel), data).unwrap();
        w.finish().unwrap();
        w.into_inner().into_inner()
    }

    #[test]
    fn other_channels_are_skipped() {
        let frame = imu("imu0", 5, 1);
        let bytes = raw_file(ENCODING, &frame.encode_to_vec());
        assert_eq!(read_frames(&bytes).unwrap(), vec![frame]);
    }

    #[test]
    fn undecodable_data_names_the_message_and_topic() {
        let bytes = raw_file(ENCODING, &[0xff, 0xff, 0xff]);
        let err = read_frames(&bytes).unwrap_err();
        assert!(
            matches!(&err, McapLogError::Decode { index: 1, topic, .. } if topic == "/pinpoint/v1/imu0"),
            "{err}"
        );
        assert!(
            err.to_string()
                .starts_with("MCAP message 1 on /pinpoint/v1/imu0: not a pinpoint.v1.SensorFrame"),
            "{err}"
        );
    }

    #[test]
    fn a_wrong_message_encoding_is_named() {
        let bytes = raw_file("json", b"{}");
        let err = read_frames(&bytes).unwrap_err();
        assert!(
            matches!(&err, McapLogError::WrongEncoding { index: 1, encoding, .. } if encoding == "json"),
            "{err}"
        );
    }
}

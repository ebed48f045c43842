//! Protobuf canonical JSON for the contract's messages.
//!
//! `pinpoint publish FILE.jsonl` reads one `SensorFrame` per line in this mapping, and the HTTP
//! API answers in it, so a frame or a state looks the same whichever way it travels.

use std::sync::OnceLock;

use prost::Message;
use prost_reflect::{DescriptorPool, DynamicMessage, SerializeOptions};

/// Why a message could not be mapped to or from JSON.
#[derive(Debug, thiserror::Error)]
pub enum JsonError {
    #[error("the built-in descriptor set does not describe {0}")]
    UnknownMessage(String),
    #[error("the descriptor set cannot be decoded: {0}")]
    Descriptors(String),
    #[error("not valid JSON for {message}: {detail}")]
    Parse { message: String, detail: String },
    #[error("cannot encode {message}: {detail}")]
    Encode { message: String, detail: String },
}

fn pool() -> Result<&'static DescriptorPool, JsonError> {
    static POOL: OnceLock<Result<DescriptorPool, String>> = OnceLock::new();
    POOL.get_or_init(|| {
        DescriptorPool::decode(crate::FILE_DESCRIPTOR_SET).map_err(|e| e.to_string())
    })
    .as_ref()
    .map_err(|e| JsonError::Descriptors(e.clone()))
}

fn descriptor(full_name: &str) -> Result<prost_reflect::MessageDescriptor, JsonError> {
    pool()?
        .get_message_by_name(full_name)
        .ok_or_else(|| JsonError::UnknownMessage(full_name.to_owned()))
}

/// Parses one message of type `full_name` (e.g. "pinpoint.v1.SensorFrame") from JSON text.
/// Unknown fields are errors.
pub fn from_json<M: Message + Default>(full_name: &str, text: &str) -> Result<M, JsonError> {
    let desc = descriptor(full_name)?;
    let mut de = serde_json::Deserializer::from_str(text);
    let parse_err = |detail: String| JsonError::Parse {
        message: full_name.to_owned(),
        detail,
    };
    let dynamic =
        DynamicMessage::deserialize(desc, &mut de).map_err(|e| parse_err(e.to_string()))?;
    de.end().map_err(|e| parse_err(e.to_string()))?;
    dynamic
        .transcode_to::<M>()
        .map_err(|e| parse_err(e.to_string()))
}

/// Writes a message of type `full_name` as a JSON value (canonical mapping: lowerCamelCase
/// names, 64-bit integers as strings, NaN as "NaN").
pub fn to_json<M: Message>(full_name: &str, message: &M) -> Result<serde_json::Value, JsonError> {
    let desc = descriptor(full_name)?;
    let encode_err = |detail: String| JsonError::Encode {
        message: full_name.to_owned(),
        detail,
    };
    let dynamic = DynamicMessage::decode(desc, message.encode_to_vec().as_slice())
        .map_err(|e| encode_err(e.to_string()))?;
    let options = SerializeOptions::new().skip_default_fields(false);
    dynamic
        .serialize_with_options(serde_json::value::Serializer, &options)
        .map_err(|e| encode_err(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::v1;

    #[test]
    fn sensor_frame_round_trips_through_canonical_json() {
        let text = r#"{"imu":{"header":{"tNs":"1000","sensorId":"imu0","seq":"3"},
            "angularRateRadS":{"x":0.1,"y":0,"z":0},"specificForceMS2":{"z":1.62}}}"#;
        let frame: v1::SensorFrame =
            from_json("pinpoint.v1.SensorFrame", text).unwrap_or_else(|e| panic!("{e}"));
        let Some(v1::sensor_frame::Frame::Imu(imu)) = &frame.frame else {
            panic!("not an imu frame: {frame:?}");
        };
        assert_eq!(imu.header.as_ref().map(|h| h.t_ns), Some(1000));
        let json = to_json("pinpoint.v1.SensorFrame", &frame).unwrap_or_else(|e| panic!("{e}"));
        let back: v1::SensorFrame = from_json("pinpoint.v1.SensorFrame", &json.to_string())
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(back, frame);
    }

    #[test]
    fn bad_json_names_the_problem() {
        let e = from_json::<v1::SensorFrame>("pinpoint.v1.SensorFrame", r#"{"imu":{"bogus":1}}"#)
            .err()
            .unwrap_or_else(|| panic!("parsed"));
        assert!(e.to_string().contains("bogus"), "{e}");
    }
}

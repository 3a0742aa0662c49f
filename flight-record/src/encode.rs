//! A message as the JSON a flight record carries, and the JSON schema of its type.

use base64::Engine;
use bytemuck::Pod;
use msgs::Message;
use serde::Serialize;
use serde_json::{json, Map, Value};

/// The JSON schema of a message type, derived from its serialized default: every `f64` a
/// number or null (JSON has no NaN or infinity; `raw` keeps them), integers, fixed-length
/// arrays, and the `raw` bytes.
pub fn json_schema<M: Serialize + Default>(title: &str) -> Value {
    let v = serde_json::to_value(M::default()).unwrap_or(Value::Null);
    let mut s = schema_of(&v);
    if let Value::Object(o) = &mut s {
        o.insert("title".into(), Value::String(title.into()));
        if let Some(Value::Object(p)) = o.get_mut("properties") {
            p.insert(
                "raw".into(),
                json!({"type": "string", "contentEncoding": "base64",
                       "description": "the message's repr(C) bytes (msgs::wire)"}),
            );
        }
        if let Some(Value::Array(r)) = o.get_mut("required") {
            r.push(Value::String("raw".into()));
        }
    }
    s
}

fn schema_of(v: &Value) -> Value {
    match v {
        Value::Number(n) if n.is_f64() => json!({"type": ["number", "null"]}),
        Value::Number(_) => json!({"type": "integer", "minimum": 0}),
        Value::Array(a) => json!({
            "type": "array",
            "items": a.first().map_or(json!({}), schema_of),
            "minItems": a.len(),
            "maxItems": a.len(),
        }),
        Value::Object(o) => {
            let props: Map<String, Value> =
                o.iter().map(|(k, v)| (k.clone(), schema_of(v))).collect();
            let required: Vec<Value> = o.keys().map(|k| Value::String(k.clone())).collect();
            json!({
                "type": "object",
                "properties": props,
                "required": required,
                "additionalProperties": false,
            })
        }
        Value::Bool(_) => json!({"type": "boolean"}),
        _ => json!({}),
    }
}

/// The message's bytes, base64.
pub fn raw_of<M: Message + Pod>(m: &M) -> String {
    base64::engine::general_purpose::STANDARD.encode(msgs::wire::bytes_of(m))
}

#[derive(Serialize)]
struct Recorded<'a, M: Serialize> {
    #[serde(flatten)]
    message: &'a M,
    raw: String,
}

/// The message as one JSON object: its fields, then `raw`.
pub fn message_json<M: Message + Pod + Serialize>(m: &M) -> serde_json::Result<Vec<u8>> {
    serde_json::to_vec(&Recorded {
        message: m,
        raw: raw_of(m),
    })
}

/// The message a record's `raw` field holds.
pub fn message_from_raw<M: Message + Pod>(raw: &str) -> Result<M, String> {
    let bytes = base64::engine::general_purpose::STANDARD
        .decode(raw)
        .map_err(|e| format!("raw: not base64: {e}"))?;
    msgs::wire::from_bytes(&bytes).map_err(|e| format!("raw: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use msgs::{Header, ImuSample, MotorCommand};

    #[test]
    fn a_message_reads_back_from_its_json_bit_for_bit() {
        let m = ImuSample {
            header: Header::new(1, 2, 3, 4),
            gyro: [f64::NAN, f64::INFINITY, -0.0],
            accel: [0.1, 0.2, 0.30000000000000004],
            mag: [0.5, 0.0, 0.866],
        };
        let v: Value = serde_json::from_slice(&message_json(&m).expect("json")).expect("parse");
        // Non-finite numbers are null; the raw bytes keep them.
        assert_eq!(v["gyro"][0], Value::Null);
        assert_eq!(v["accel"][2].as_f64(), Some(0.30000000000000004));
        assert_eq!(v["header"]["seq"], 2);
        let back: ImuSample = message_from_raw(v["raw"].as_str().expect("raw")).expect("raw");
        assert_eq!(msgs::wire::bytes_of(&back), msgs::wire::bytes_of(&m));
        assert!(message_from_raw::<MotorCommand>(v["raw"].as_str().unwrap_or("")).is_err());
    }

    #[test]
    fn the_schema_names_every_field_with_its_type() {
        let s = json_schema::<ImuSample>("quad.ImuSample");
        assert_eq!(s["title"], "quad.ImuSample");
        assert_eq!(s["properties"]["gyro"]["maxItems"], 3);
        assert_eq!(
            s["properties"]["gyro"]["items"]["type"],
            json!(["number", "null"])
        );
        assert_eq!(
            s["properties"]["header"]["properties"]["seq"]["type"],
            "integer"
        );
        let req = s["required"].as_array().expect("required");
        assert!(req.contains(&json!("raw")) && req.contains(&json!("mag")));
    }
}

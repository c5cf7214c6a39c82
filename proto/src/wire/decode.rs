//! Decodes the uplink's messages and records without serde's buffering of tagged and flattened content.

use serde::de::{self, IgnoredAny, MapAccess, Visitor};
use serde::{Deserialize, Deserializer};

use super::{
    AgentMsg, EventRecord, OdometryRecord, RecordBody, SeqRecord, StreamKind, Telemetry,
    TeleopRecord,
};
use crate::FollowerRecord;
use crate::rawscan::ScanRecord;

/// The message's `type`, read on a first pass that skips everything else.
#[derive(Deserialize)]
struct Tag<'a> {
    #[serde(rename = "type", borrow)]
    kind: std::borrow::Cow<'a, str>,
}

/// The fields of [`AgentMsg::Telemetry`].
#[derive(Deserialize)]
struct TelemetryFields {
    telemetry: Telemetry,
}

/// The fields of [`AgentMsg::Records`].
#[derive(Deserialize)]
struct RecordsFields {
    run: String,
    stream: StreamKind,
    records: Vec<SeqRecord>,
}

impl AgentMsg {
    /// One message from its JSON text, as `serde_json::from_str` reads it but without
    /// buffering the whole message first (the server reads twenty thousand a second).
    pub fn from_json(text: &str) -> Result<Self, serde_json::Error> {
        agent_msg(text)
    }
}

/// One message from its JSON text: telemetry and record batches (nearly every message) are
/// read straight into their fields; the rest as the derived `Deserialize` reads them.
fn agent_msg(text: &str) -> Result<AgentMsg, serde_json::Error> {
    let tag: Tag<'_> = serde_json::from_str(text)?;
    match &*tag.kind {
        "telemetry" => {
            let f: TelemetryFields = serde_json::from_str(text)?;
            Ok(AgentMsg::Telemetry {
                telemetry: f.telemetry,
            })
        }
        "records" => {
            let f: RecordsFields = serde_json::from_str(text)?;
            Ok(AgentMsg::Records {
                run: f.run,
                stream: f.stream,
                records: f.records,
            })
        }
        _ => serde_json::from_str(text),
    }
}

/// The keys a record may have.
#[derive(Deserialize)]
#[serde(field_identifier, rename_all = "snake_case")]
enum Field {
    Seq,
    ParamVersion,
    Step,
    Odometry,
    Scan,
    /// A scan packed (`scan_pack`): what agents write.
    ScanZ,
    Event,
    Teleop,
    #[serde(other)]
    Other,
}

/// The body a record key holds, read from the map (None for a key that is not a body).
fn body_value<'de, A: MapAccess<'de>>(
    field: &Field,
    map: &mut A,
) -> Result<Option<RecordBody>, A::Error> {
    Ok(Some(match field {
        Field::Step => RecordBody::Step {
            step: map.next_value::<FollowerRecord>()?,
        },
        Field::Odometry => RecordBody::Odometry {
            odometry: map.next_value::<OdometryRecord>()?,
        },
        Field::Scan => RecordBody::Scan {
            scan: map.next_value::<Box<ScanRecord>>()?,
        },
        Field::ScanZ => {
            let packed = map.next_value::<std::borrow::Cow<'de, str>>()?;
            RecordBody::Scan {
                scan: Box::new(crate::scan_pack::unpack(&packed).map_err(de::Error::custom)?),
            }
        }
        Field::Event => RecordBody::Event {
            event: map.next_value::<EventRecord>()?,
        },
        Field::Teleop => RecordBody::Teleop {
            teleop: map.next_value::<TeleopRecord>()?,
        },
        Field::Seq | Field::ParamVersion | Field::Other => return Ok(None),
    }))
}

/// Notes a body, refusing a second one.
fn one_body<E: de::Error>(slot: &mut Option<RecordBody>, body: RecordBody) -> Result<(), E> {
    if slot.is_some() {
        return Err(E::custom(
            "a record holds one of step, odometry, scan, event and teleop",
        ));
    }
    *slot = Some(body);
    Ok(())
}

const NO_BODY: &str = "one of step, odometry, scan and event";

struct SeqRecordVisitor;

impl<'de> Visitor<'de> for SeqRecordVisitor {
    type Value = SeqRecord;

    fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("a record: seq, param_version and one of step, odometry, scan and event")
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<SeqRecord, A::Error> {
        let (mut seq, mut param_version, mut body) = (None, None, None);
        while let Some(field) = map.next_key::<Field>()? {
            match field {
                Field::Seq => seq = Some(map.next_value::<u64>()?),
                Field::ParamVersion => param_version = Some(map.next_value::<u32>()?),
                Field::Other => {
                    map.next_value::<IgnoredAny>()?;
                }
                _ => {
                    if let Some(b) = body_value(&field, &mut map)? {
                        one_body(&mut body, b)?;
                    }
                }
            }
        }
        Ok(SeqRecord {
            seq: seq.ok_or_else(|| de::Error::missing_field("seq"))?,
            param_version: param_version
                .ok_or_else(|| de::Error::missing_field("param_version"))?,
            body: body.ok_or_else(|| de::Error::missing_field(NO_BODY))?,
        })
    }
}

impl<'de> Deserialize<'de> for SeqRecord {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_map(SeqRecordVisitor)
    }
}

struct BodyVisitor;

impl<'de> Visitor<'de> for BodyVisitor {
    type Value = RecordBody;

    fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("a record body: one of step, odometry, scan, event and teleop")
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<RecordBody, A::Error> {
        let mut body = None;
        while let Some(field) = map.next_key::<Field>()? {
            match body_value(&field, &mut map)? {
                Some(b) => one_body(&mut body, b)?,
                None => {
                    map.next_value::<IgnoredAny>()?;
                }
            }
        }
        body.ok_or_else(|| de::Error::missing_field(NO_BODY))
    }
}

impl<'de> Deserialize<'de> for RecordBody {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_map(BodyVisitor)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::EventKind;

    fn batch() -> AgentMsg {
        let step = FollowerRecord {
            time_s: 12.5,
            ..FollowerRecord::default()
        };
        let event = EventRecord {
            time_s: 13.0,
            kind: EventKind::ServerLost,
            detail: "gone \"ahead\"".into(),
        };
        AgentMsg::Records {
            run: "r1".into(),
            stream: StreamKind::Step,
            records: vec![
                SeqRecord {
                    seq: 7,
                    param_version: 2,
                    body: RecordBody::Step { step },
                },
                SeqRecord {
                    seq: 8,
                    param_version: 2,
                    body: RecordBody::Event { event },
                },
            ],
        }
    }

    #[test]
    fn every_message_reads_back_as_it_was_written() {
        let msgs = [
            batch(),
            AgentMsg::Telemetry {
                telemetry: Telemetry {
                    time_s: 1.5,
                    distance_m: Some(0.4),
                    ..Telemetry::default()
                },
            },
            AgentMsg::Pong {
                id: 3,
                agent_time_s: 2.0,
            },
            AgentMsg::Stopped { run: "r2".into() },
        ];
        for m in msgs {
            let text = serde_json::to_string(&m).unwrap_or_default();
            let fast = agent_msg(&text).map_err(|e| e.to_string());
            let derived = serde_json::from_str::<AgentMsg>(&text).map_err(|e| e.to_string());
            assert_eq!(fast, Ok(m.clone()), "{text}");
            assert_eq!(derived, Ok(m), "{text}");
        }
    }

    #[test]
    fn bad_messages_are_refused_with_a_reason() {
        let cases = [
            (
                r#"{"type":"records","run":"r","stream":"step","records":[{"seq":1,"param_version":1}]}"#,
                NO_BODY,
            ),
            (
                r#"{"type":"records","run":"r","stream":"step","records":[{"seq":1,"param_version":1,"event":{"time_s":1,"kind":"error","detail":""},"event":{"time_s":2,"kind":"error","detail":""}}]}"#,
                "holds one of",
            ),
            (
                r#"{"type":"records","run":"r","stream":"nope","records":[]}"#,
                "nope",
            ),
            (r#"{"type":"telemetry"}"#, "telemetry"),
            (r#"{"run":"r"}"#, "type"),
            (r#"{"type":"warp","run":"r"}"#, "warp"),
            ("{\"type\":\"telemetry\",", "EOF"),
        ];
        for (text, says) in cases {
            match agent_msg(text) {
                Ok(m) => panic!("{text} was read as {m:?}"),
                Err(e) => assert!(e.to_string().contains(says), "{text}: {e}"),
            }
        }
    }

    #[test]
    fn a_body_alone_reads_back_and_ignores_unknown_keys() {
        let body = RecordBody::Odometry {
            odometry: OdometryRecord {
                time_s: 1.0,
                pose: crate::Pose2::default(),
                velocity_mps: 0.25,
            },
        };
        let text = serde_json::to_string(&body).unwrap_or_default();
        let with_extra = text.replacen('{', r#"{"note":[1,{"a":2}],"#, 1);
        assert_eq!(
            serde_json::from_str::<RecordBody>(&with_extra).ok(),
            Some(body)
        );
    }
}

//! JSON Schemas of the JSON channels, from the same type descriptions as the server's OpenAPI
//! document (utoipa), with every reference inlined so a Foxglove client needs nothing else.

use serde_json::{Map, Value};
use utoipa::ToSchema;

/// The self-contained JSON Schema (draft 2020-12) of `T`.
pub fn json_schema<T: ToSchema>() -> Value {
    let mut parts = Vec::new();
    T::schemas(&mut parts);
    let defs: Map<String, Value> = parts
        .into_iter()
        .map(|(name, s)| (name, serde_json::to_value(s).unwrap_or(Value::Null)))
        .collect();
    let mut root = serde_json::to_value(T::schema()).unwrap_or(Value::Null);
    inline(&mut root, &defs, 0);
    if let Value::Object(m) = &mut root {
        m.insert(
            "$schema".into(),
            "https://json-schema.org/draft/2020-12/schema".into(),
        );
        m.insert("title".into(), T::name().into_owned().into());
    }
    root
}

/// Replaces `{"$ref": "#/components/schemas/X"}` by X's schema, recursively (the types are
/// not recursive; the depth bound only stops a mistake from looping).
fn inline(v: &mut Value, defs: &Map<String, Value>, depth: usize) {
    if depth > 32 {
        return;
    }
    match v {
        Value::Object(m) => {
            let target = m
                .get("$ref")
                .and_then(Value::as_str)
                .and_then(|r| r.strip_prefix("#/components/schemas/"))
                .and_then(|name| defs.get(name))
                .cloned();
            if let Some(mut def) = target {
                inline(&mut def, defs, depth + 1);
                *v = def;
                return;
            }
            for child in m.values_mut() {
                inline(child, defs, depth + 1);
            }
        }
        Value::Array(items) => items.iter_mut().for_each(|c| inline(c, defs, depth + 1)),
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nested_types_are_inlined() {
        let s = json_schema::<convoy_proto::ScanRecord>();
        let text = s.to_string();
        assert!(!text.contains("$ref"), "{text}");
        assert_eq!(s["properties"]["pose"]["properties"]["x"]["type"], "number");
        assert_eq!(s["properties"]["ranges_mm"]["type"], "string");
        assert_eq!(s["title"], "ScanRecord");
    }
}

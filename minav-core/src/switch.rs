//! Optional config tables that a file can switch on or off: `[table]` (or `table = true`) is
//! on at the table's defaults, a table with fields is on with those, `table = false` is off.
//!
//! Config files are merged over a defaults table key by key, so a default that is on (a
//! `Some` table) could not otherwise be turned off by a file; `false` replaces the table.
//! Apply it with `#[serde(deserialize_with = "minav_core::switch::table")]` on an
//! `Option<T>` field (with a `default` on the field or its struct); it also reads the `null`
//! that JSON writes for `None`, so configs read back from `meta.json` still load.
//!
//! ```
//! #[derive(Debug, Default, PartialEq, serde::Deserialize)]
//! #[serde(deny_unknown_fields, default)]
//! struct Extra { k: u32 }
//!
//! #[derive(Debug, Default, serde::Deserialize)]
//! #[serde(deny_unknown_fields, default)]
//! struct Config {
//!     #[serde(deserialize_with = "minav_core::switch::table")]
//!     extra: Option<Extra>,
//! }
//!
//! let read = |text: &str| serde_json::from_str::<Config>(text).map(|c| c.extra);
//! assert_eq!(read(r#"{"extra": {}}"#).unwrap(), Some(Extra { k: 0 }));
//! assert_eq!(read(r#"{"extra": {"k": 3}}"#).unwrap(), Some(Extra { k: 3 }));
//! assert_eq!(read(r#"{"extra": true}"#).unwrap(), Some(Extra { k: 0 }));
//! assert_eq!(read(r#"{"extra": false}"#).unwrap(), None);
//! assert_eq!(read(r#"{"extra": null}"#).unwrap(), None);
//! assert!(read(r#"{"extra": {"j": 1}}"#).unwrap_err().to_string().contains("unknown field `j`"));
//! assert!(read(r#"{"extra": 1}"#).unwrap_err().to_string().contains("or false (off)"));
//! ```

use std::fmt;
use std::marker::PhantomData;

use serde::de::{self, Deserialize, Deserializer, MapAccess, Visitor};
use serde::{Serialize, Serializer};

/// Reads an optional table: a table is `Some` of it, `true` is `Some(T::default())`, `false`
/// and `null` are `None`. The table's own errors (an unknown field, a wrong type) pass through.
///
/// # Errors
///
/// Any other value, or a table that is not a `T`.
pub fn table<'de, D, T>(deserializer: D) -> Result<Option<T>, D::Error>
where
    D: Deserializer<'de>,
    T: Deserialize<'de> + Default,
{
    deserializer.deserialize_any(Switch(PhantomData))
}

/// Writes an optional table as [`table`] reads it back: `Some` as the table, `None` as `false`.
/// Formats without a null (TOML) would otherwise leave the field out, and reading it back
/// would take the default, which may be on. Apply it with
/// `#[serde(serialize_with = "minav_core::switch::write")]` beside `deserialize_with`.
///
/// ```
/// #[derive(Debug, PartialEq, serde::Serialize)]
/// struct Config {
///     #[serde(serialize_with = "minav_core::switch::write")]
///     extra: Option<u32>,
/// }
/// assert_eq!(serde_json::to_string(&Config { extra: None }).unwrap(), r#"{"extra":false}"#);
/// assert_eq!(serde_json::to_string(&Config { extra: Some(3) }).unwrap(), r#"{"extra":3}"#);
/// ```
///
/// # Errors
///
/// The serializer's.
pub fn write<S: Serializer, T: Serialize>(value: &Option<T>, serializer: S) -> Result<S::Ok, S::Error> {
    match value {
        Some(v) => v.serialize(serializer),
        None => serializer.serialize_bool(false),
    }
}

struct Switch<T>(PhantomData<T>);

impl<'de, T: Deserialize<'de> + Default> Visitor<'de> for Switch<T> {
    type Value = Option<T>;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a table, or true (on, at its defaults) or false (off)")
    }

    fn visit_bool<E: de::Error>(self, on: bool) -> Result<Self::Value, E> {
        Ok(on.then(T::default))
    }

    fn visit_unit<E: de::Error>(self) -> Result<Self::Value, E> {
        Ok(None)
    }

    fn visit_none<E: de::Error>(self) -> Result<Self::Value, E> {
        Ok(None)
    }

    fn visit_some<D: Deserializer<'de>>(self, deserializer: D) -> Result<Self::Value, D::Error> {
        deserializer.deserialize_any(self)
    }

    fn visit_map<A: MapAccess<'de>>(self, map: A) -> Result<Self::Value, A::Error> {
        T::deserialize(de::value::MapAccessDeserializer::new(map)).map(Some)
    }
}

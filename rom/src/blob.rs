//! Float arrays of a model file stored out of line: model format 2 keeps the structure of a
//! model as JSON and its large arrays (training inputs and outputs, Kriging coefficients,
//! matrices) as raw little-endian `f64` in one block after it, so a load copies bytes
//! instead of parsing decimal numbers (0.3 s → milliseconds for the full blender).
//!
//! A field marked `#[serde(with = "crate::blob")]` serialises, while a [`write_scope`] is
//! open on the thread, as `{"blob": [offset, len]}` (offset and length in `f64` values)
//! with its values appended to the block, and otherwise as a plain JSON array (format 1).
//! It deserialises either form; a reference reads the block that a [`read_scope`] opened on
//! the thread, and one outside it, or outside a scope, is an error. The scopes are thread
//! local because serde gives a field no context of its own; each is closed when its guard
//! drops, error or not.

use std::cell::RefCell;

use serde::de::Error as _;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

thread_local! {
    static SINK: RefCell<Option<Vec<u8>>> = const { RefCell::new(None) };
    static SOURCE: RefCell<Option<Vec<u8>>> = const { RefCell::new(None) };
}

/// An open write scope; [`WriteScope::finish`] returns the block.
pub struct WriteScope(());

/// Open a write scope on this thread: fields serialised until [`WriteScope::finish`] go to
/// the block.
pub fn write_scope() -> WriteScope {
    SINK.with(|s| *s.borrow_mut() = Some(Vec::new()));
    WriteScope(())
}

impl WriteScope {
    /// Close the scope and return the block.
    pub fn finish(self) -> Vec<u8> {
        SINK.with(|s| s.borrow_mut().take()).unwrap_or_default()
    }
}

impl Drop for WriteScope {
    fn drop(&mut self) {
        SINK.with(|s| s.borrow_mut().take());
    }
}

/// An open read scope; closed on drop.
pub struct ReadScope(());

/// Open a read scope on this thread over `block`.
pub fn read_scope(block: Vec<u8>) -> ReadScope {
    SOURCE.with(|s| *s.borrow_mut() = Some(block));
    ReadScope(())
}

impl Drop for ReadScope {
    fn drop(&mut self) {
        SOURCE.with(|s| s.borrow_mut().take());
    }
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Ref {
    blob: (u64, u64),
}

#[derive(Deserialize)]
#[serde(untagged)]
enum Repr {
    Inline(Vec<f64>),
    Ref(Ref),
}

/// Serialise `v` (see the module docs).
pub fn serialize<S: Serializer>(v: &[f64], s: S) -> Result<S::Ok, S::Error> {
    let r = SINK.with(|sink| {
        sink.borrow_mut().as_mut().map(|buf| {
            let offset = (buf.len() / 8) as u64;
            buf.reserve(v.len() * 8);
            for x in v {
                buf.extend_from_slice(&x.to_le_bytes());
            }
            Ref {
                blob: (offset, v.len() as u64),
            }
        })
    });
    match r {
        Some(r) => r.serialize(s),
        None => v.serialize(s),
    }
}

/// Deserialise what [`serialize`] wrote, in either form.
pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
    match Repr::deserialize(d)? {
        Repr::Inline(v) => Ok(v),
        Repr::Ref(Ref {
            blob: (offset, len),
        }) => SOURCE.with(|src| {
            let src = src.borrow();
            let block = src
                .as_ref()
                .ok_or_else(|| D::Error::custom("array stored out of line, but no block"))?;
            let range = offset
                .checked_mul(8)
                .zip(len.checked_mul(8))
                .and_then(|(a, l)| Some((usize::try_from(a).ok()?, usize::try_from(l).ok()?)))
                .and_then(|(a, l)| Some(a..a.checked_add(l)?))
                .and_then(|r| block.get(r))
                .ok_or_else(|| {
                    D::Error::custom(format!(
                        "array [{offset}, +{len}) outside the {}-byte block",
                        block.len()
                    ))
                })?;
            Ok(range
                .chunks_exact(8)
                .map(|c| {
                    let mut b = [0u8; 8];
                    b.copy_from_slice(c);
                    f64::from_le_bytes(b)
                })
                .collect())
        }),
    }
}

/// One array, borrowed, serialised out of line (an element of [`nested`] or [`optional`]).
struct One<'a>(&'a [f64]);

impl Serialize for One<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        serialize(self.0, s)
    }
}

/// One array, owned, read inline or out of line.
#[derive(Deserialize)]
struct Owned(#[serde(with = "self")] Vec<f64>);

/// The same for a list of arrays (`#[serde(with = "crate::blob::nested")]`).
pub mod nested {
    use super::{One, Owned};
    use serde::{Deserialize, Deserializer, Serializer};

    /// Serialise.
    pub fn serialize<S: Serializer>(v: &[Vec<f64>], s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(v.iter().map(|x| One(x)))
    }

    /// Deserialise.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<Vec<f64>>, D::Error> {
        Ok(Vec::<Owned>::deserialize(d)?
            .into_iter()
            .map(|o| o.0)
            .collect())
    }
}

/// The same for an optional array (`#[serde(default, with = "crate::blob::optional")]`).
pub mod optional {
    use super::{One, Owned};
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    /// Serialise.
    pub fn serialize<S: Serializer>(v: &Option<Vec<f64>>, s: S) -> Result<S::Ok, S::Error> {
        v.as_deref().map(One).serialize(s)
    }

    /// Deserialise.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<Vec<f64>>, D::Error> {
        Ok(Option::<Owned>::deserialize(d)?.map(|o| o.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, PartialEq, Serialize, Deserialize)]
    struct T {
        #[serde(with = "crate::blob")]
        a: Vec<f64>,
        #[serde(with = "crate::blob::nested")]
        b: Vec<Vec<f64>>,
        #[serde(default, with = "crate::blob::optional")]
        c: Option<Vec<f64>>,
    }

    fn sample() -> T {
        T {
            a: vec![1.5, -0.0, f64::MIN_POSITIVE, 1e300],
            b: vec![vec![], vec![3.0, 4.0]],
            c: Some(vec![2.5, -7.0]),
        }
    }

    #[test]
    fn arrays_round_trip_out_of_line_bit_for_bit() {
        let scope = write_scope();
        let json = serde_json::to_string(&sample()).unwrap();
        let block = scope.finish();
        assert!(json.contains("\"blob\""), "{json}");
        assert_eq!(block.len(), 8 * 8, "4 + 2 + 2 values out of line");
        let _r = read_scope(block);
        let back: T = serde_json::from_str(&json).unwrap();
        assert_eq!(
            back.a.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            sample().a.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
        assert_eq!(back.b, sample().b);
        assert_eq!(back.c, sample().c);
        let none: T = serde_json::from_str(r#"{"a": [], "b": []}"#).unwrap();
        assert_eq!(none.c, None, "a missing optional array reads as None");
    }

    #[test]
    fn inline_arrays_still_read_and_bad_references_are_errors() {
        let json = serde_json::to_string(&sample()).unwrap();
        assert!(!json.contains("blob"), "no scope: plain arrays");
        assert_eq!(serde_json::from_str::<T>(&json).unwrap(), sample());
        let r = r#"{"a": {"blob": [0, 4]}, "b": []}"#;
        assert!(serde_json::from_str::<T>(r).is_err(), "no block open");
        let _s = read_scope(vec![0; 16]);
        assert!(
            serde_json::from_str::<T>(r).is_err(),
            "past the end of the block"
        );
        let huge = r#"{"a": {"blob": [18446744073709551615, 2]}, "b": []}"#;
        assert!(
            serde_json::from_str::<T>(huge).is_err(),
            "overflowing offset"
        );
        let ok = r#"{"a": {"blob": [1, 1]}, "b": []}"#;
        assert_eq!(serde_json::from_str::<T>(ok).unwrap().a, vec![0.0]);
    }
}

//! Float arrays of a model file stored out of line: model format 2 keeps the structure of a
//! model as JSON and its large arrays (training inputs and outputs, Kriging coefficients,
//! matrices) as raw little-endian `f64` in one block after it, so a load copies bytes
//! instead of parsing decimal numbers (0.3 s → milliseconds for the full blender).
//!
//! A field marked `#[serde(with = "crate::blob")]` serialises, while a [`write_scope`] is
//! open on the thread, as `{"blob": [offset, len]}` (offset and length in `f64` values)
//! with its values appended to the block, and otherwise as a plain JSON array (format 1).
//! It deserialises either form; a reference reads the block that a [`read_scope`] opened on
//! the thread (the block in memory) or a [`stream_scope`] (the block read from a reader as
//! the arrays are met, in order: what a model load uses), and one outside it, or outside a
//! scope, is an error. The scopes are thread
//! local because serde gives a field no context of its own; each is closed when its guard
//! drops, error or not.

use std::cell::RefCell;
use std::io::Read;

use serde::de::Error as _;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

thread_local! {
    static SINK: RefCell<Option<Vec<u8>>> = const { RefCell::new(None) };
    static SOURCE: RefCell<Option<Source>> = const { RefCell::new(None) };
}

/// Where the arrays of a read scope come from.
enum Source {
    /// The whole block in memory.
    Block(Vec<u8>),
    /// The block read as the arrays are met ([`stream_scope`]).
    Stream(Stream),
}

/// A block of `len` values read in one pass; `pos` values of it consumed.
struct Stream {
    reader: Box<dyn Read>,
    pos: u64,
    len: u64,
    /// Bytes in flight, [`CHUNK`] at most.
    buf: Vec<u8>,
    /// Leave the arrays of [`nested`] lists unread ([`stream_scope_without_lists`]).
    skip_lists: bool,
}

/// Bytes converted at a time when a stream is read (64 KiB).
const CHUNK: usize = 1 << 16;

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
    SOURCE.with(|s| *s.borrow_mut() = Some(Source::Block(block)));
    ReadScope(())
}

/// An open stream scope ([`stream_scope`]); [`StreamScope::finish`] reads what the arrays
/// left of the block and returns its length.
pub struct StreamScope(());

/// Open a read scope on this thread over the next `len_bytes` bytes of `reader`, read as the
/// arrays are met: each array is read straight into its own vector, so the block is never
/// held whole in memory (a model load touches half the memory it would otherwise). The
/// arrays must appear in the block in the order they are deserialised (the order
/// [`serialize`] wrote them, which is the order of the JSON); a reference behind the
/// position already read is an error, one ahead of it skips the bytes between.
pub fn stream_scope(reader: Box<dyn Read>, len_bytes: u64) -> StreamScope {
    open_stream(reader, len_bytes, false)
}

/// [`stream_scope`], except that the arrays of every [`nested`] list stored out of line are
/// not read: each reads as an empty vector (one per array, so the list keeps its length)
/// and its bytes are skipped. The Kriging models' training outputs are the only such lists,
/// and a prediction does not read them.
pub fn stream_scope_without_lists(reader: Box<dyn Read>, len_bytes: u64) -> StreamScope {
    open_stream(reader, len_bytes, true)
}

fn open_stream(reader: Box<dyn Read>, len_bytes: u64, skip_lists: bool) -> StreamScope {
    let stream = Stream {
        reader,
        pos: 0,
        len: len_bytes / 8,
        buf: Vec::new(),
        skip_lists,
    };
    SOURCE.with(|s| *s.borrow_mut() = Some(Source::Stream(stream)));
    StreamScope(())
}

/// Whether the open scope leaves [`nested`] lists unread.
fn skipping_lists() -> bool {
    SOURCE.with(|s| matches!(&*s.borrow(), Some(Source::Stream(st)) if st.skip_lists))
}

impl StreamScope {
    /// Close the scope, reading the bytes no array referred to; the bytes of the block read
    /// in all (fewer than announced where the reader ended early).
    pub fn finish(self) -> std::io::Result<u64> {
        match SOURCE.with(|s| s.borrow_mut().take()) {
            Some(Source::Stream(mut st)) => {
                let rest = std::io::copy(&mut st.reader, &mut std::io::sink())?;
                Ok(st.pos * 8 + rest)
            }
            _ => Ok(0),
        }
    }
}

impl Drop for StreamScope {
    fn drop(&mut self) {
        SOURCE.with(|s| s.borrow_mut().take());
    }
}

/// Values `[offset, offset + len)` of the stream, read in order.
fn read_stream(st: &mut Stream, offset: u64, len: u64) -> Result<Vec<f64>, String> {
    let end = offset
        .checked_add(len)
        .filter(|&e| e <= st.len)
        .ok_or_else(|| {
            format!(
                "array [{offset}, +{len}) outside the {}-byte block",
                st.len * 8
            )
        })?;
    if offset < st.pos {
        return Err(format!(
            "array [{offset}, +{len}) behind the {} values already read: the block is read in \
             the order of the arrays",
            st.pos
        ));
    }
    let truncated =
        |e: std::io::Error| format!("array [{offset}, +{len}): {e} (the file is truncated)");
    let gap = (offset - st.pos) * 8;
    let skipped =
        std::io::copy(&mut (&mut st.reader).take(gap), &mut std::io::sink()).map_err(truncated)?;
    if skipped != gap {
        return Err(truncated(std::io::ErrorKind::UnexpectedEof.into()));
    }
    // `len` is bounded by the block's announced length; the vector grows as the bytes
    // arrive, so a length beyond the file costs no allocation beyond what it holds.
    let n = usize::try_from(len).map_err(|_| format!("array of {len} values"))?;
    let mut v = Vec::with_capacity(n.min(1 << 23));
    let mut left = n;
    while left > 0 {
        let take = (left * 8).min(CHUNK);
        if st.buf.len() < take {
            st.buf.resize(take, 0);
        }
        let buf = &mut st.buf[..take];
        st.reader.read_exact(buf).map_err(truncated)?;
        v.extend(buf.chunks_exact(8).map(|c| {
            let mut b = [0u8; 8];
            b.copy_from_slice(c);
            f64::from_le_bytes(b)
        }));
        left -= take / 8;
    }
    st.pos = end;
    Ok(v)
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
            let mut src = src.borrow_mut();
            let block = match src.as_mut() {
                Some(Source::Block(b)) => b,
                Some(Source::Stream(st)) => {
                    return read_stream(st, offset, len).map_err(D::Error::custom)
                }
                None => return Err(D::Error::custom("array stored out of line, but no block")),
            };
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

    /// Deserialise (out-of-line arrays as empty vectors under
    /// [`stream_scope_without_lists`](super::stream_scope_without_lists)).
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<Vec<f64>>, D::Error> {
        if super::skipping_lists() {
            return Ok(Vec::<super::Repr>::deserialize(d)?
                .into_iter()
                .map(|r| match r {
                    super::Repr::Inline(v) => v,
                    super::Repr::Ref(_) => Vec::new(),
                })
                .collect());
        }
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
    fn a_streamed_block_reads_in_order_skips_gaps_and_refuses_going_back() {
        let scope = write_scope();
        let json = serde_json::to_string(&sample()).unwrap();
        let block = scope.finish();
        let stream = |block: Vec<u8>| {
            let len = block.len() as u64;
            stream_scope(Box::new(std::io::Cursor::new(block)), len)
        };
        let s = stream(block.clone());
        let back: T = serde_json::from_str(&json).unwrap();
        assert_eq!(back, sample());
        assert_eq!(s.finish().unwrap(), block.len() as u64);
        // References ahead of the position skip the values between; the unread tail is
        // drained and counted.
        let s = stream(vec![0; 8 * 6]);
        let gap = r#"{"a": {"blob": [2, 1]}, "b": [{"blob": [4, 1]}]}"#;
        let t: T = serde_json::from_str(gap).unwrap();
        assert_eq!((t.a, t.b), (vec![0.0], vec![vec![0.0]]));
        assert_eq!(s.finish().unwrap(), 48);
        // Going back, past the end, or a block shorter than announced: errors.
        for bad in [
            r#"{"a": {"blob": [2, 1]}, "b": [{"blob": [1, 1]}]}"#,
            r#"{"a": {"blob": [5, 2]}, "b": []}"#,
        ] {
            let _s = stream(vec![0; 8 * 6]);
            assert!(serde_json::from_str::<T>(bad).is_err(), "{bad}");
        }
        let _s = stream_scope(Box::new(std::io::Cursor::new(vec![0; 8])), 48);
        let e = serde_json::from_str::<T>(r#"{"a": {"blob": [0, 4]}, "b": []}"#).unwrap_err();
        assert!(e.to_string().contains("truncated"), "{e}");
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

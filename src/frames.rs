//! Frame ranges in the grammar render farms use (OpenJD and Deadline):
//! a comma-separated list of items, each `N`, `A-B` or `A-B:S`, e.g.
//! `1-100`, `1-100:5`, `1,3,7-20:2`. Frame numbers are non-negative
//! integers, ranges go upwards (`A ≤ B`) and steps are at least 1.
//!
//! [`FrameRange::parse`] never panics; its errors name the offending item.
//! [`FrameRange`]'s `Display` writes the items back in the same grammar, so
//! `parse(range.to_string()) == range`.

use std::fmt;

/// Largest frame number accepted (keeps expansions and file names sane).
pub const MAX_FRAME: u64 = 99_999_999;

/// Largest number of frames one range may expand to.
pub const MAX_FRAMES: usize = 10_000_000;

/// One item of a frame range.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RangeItem {
    /// A single frame `N`.
    Single(u64),
    /// `start-end:step` (`step` 1 is written as `start-end`).
    Span {
        /// First frame.
        start: u64,
        /// Last frame (included when `(end − start)` is a multiple of `step`).
        end: u64,
        /// Step, at least 1.
        step: u64,
    },
}

/// A parsed frame range: its items in the order written.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FrameRange {
    /// The items, as written.
    pub items: Vec<RangeItem>,
}

/// Why a frame range did not parse.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("bad frame range {input:?}: {reason} (expected e.g. `1-100`, `1-100:5` or `1,3,7-20:2`)")]
pub struct FrameRangeError {
    /// The whole input.
    pub input: String,
    /// What is wrong, naming the item.
    pub reason: String,
}

fn parse_number(s: &str, what: &str, item: &str) -> Result<u64, String> {
    let s = s.trim();
    if s.is_empty() {
        return Err(format!("item {item:?} is missing its {what}"));
    }
    if !s.bytes().all(|b| b.is_ascii_digit()) {
        return Err(format!(
            "{what} {s:?} of item {item:?} is not a non-negative integer"
        ));
    }
    match s.parse::<u64>() {
        Ok(n) if n <= MAX_FRAME => Ok(n),
        _ => Err(format!(
            "{what} {s:?} of item {item:?} is above {MAX_FRAME}"
        )),
    }
}

fn parse_item(item: &str) -> Result<RangeItem, String> {
    let t = item.trim();
    if t.is_empty() {
        return Err("empty item (two commas, or a leading/trailing comma)".into());
    }
    let (span, step) = match t.split_once(':') {
        Some((a, s)) => (a, Some(s)),
        None => (t, None),
    };
    let Some((a, b)) = span.split_once('-') else {
        if step.is_some() {
            return Err(format!("item {t:?} has a step but no range `A-B`"));
        }
        return Ok(RangeItem::Single(parse_number(span, "frame", t)?));
    };
    let start = parse_number(a, "start", t)?;
    let end = parse_number(b, "end", t)?;
    let step = match step {
        Some(s) => parse_number(s, "step", t)?,
        None => 1,
    };
    if step == 0 {
        return Err(format!("item {t:?} has step 0 (steps are at least 1)"));
    }
    if end < start {
        return Err(format!("item {t:?} goes downwards ({start} > {end})"));
    }
    Ok(RangeItem::Span { start, end, step })
}

impl FrameRange {
    /// Parses `1-100`, `1-100:5`, `1,3,7-20:2` and the like. Spaces around
    /// items and separators are allowed.
    pub fn parse(input: &str) -> Result<Self, FrameRangeError> {
        let err = |reason: String| FrameRangeError {
            input: input.to_string(),
            reason,
        };
        if input.trim().is_empty() {
            return Err(err("it is empty".into()));
        }
        let items = input
            .split(',')
            .map(parse_item)
            .collect::<Result<Vec<_>, _>>()
            .map_err(err)?;
        let range = FrameRange { items };
        let count: u128 = range.items.iter().map(|i| i.len() as u128).sum();
        if count > MAX_FRAMES as u128 {
            return Err(err(format!(
                "it expands to {count} frames, more than {MAX_FRAMES}"
            )));
        }
        Ok(range)
    }

    /// A range of consecutive frames `first..=last` (`first ≤ last`).
    pub fn span(first: u64, last: u64) -> Self {
        FrameRange {
            items: vec![if first == last {
                RangeItem::Single(first)
            } else {
                RangeItem::Span {
                    start: first,
                    end: last,
                    step: 1,
                }
            }],
        }
    }

    /// The frames, sorted and without duplicates (a farm task renders each
    /// frame once, in order).
    pub fn frames(&self) -> Vec<u64> {
        let mut v: Vec<u64> = self.items.iter().flat_map(|i| i.iter()).collect();
        v.sort_unstable();
        v.dedup();
        v
    }
}

impl RangeItem {
    /// Frames of this item, in increasing order.
    pub fn iter(&self) -> impl Iterator<Item = u64> {
        let (start, end, step) = match *self {
            RangeItem::Single(n) => (n, n, 1),
            RangeItem::Span { start, end, step } => (start, end, step),
        };
        (start..=end).step_by(step.max(1) as usize)
    }

    /// Number of frames of this item.
    pub fn len(&self) -> u64 {
        match *self {
            RangeItem::Single(_) => 1,
            RangeItem::Span { start, end, step } => (end - start) / step.max(1) + 1,
        }
    }

    /// Never true: every item holds at least one frame.
    pub fn is_empty(&self) -> bool {
        false
    }
}

impl fmt::Display for RangeItem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            RangeItem::Single(n) => write!(f, "{n}"),
            RangeItem::Span {
                start,
                end,
                step: 1,
            } => write!(f, "{start}-{end}"),
            RangeItem::Span { start, end, step } => write!(f, "{start}-{end}:{step}"),
        }
    }
}

impl fmt::Display for FrameRange {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (k, item) in self.items.iter().enumerate() {
            if k > 0 {
                f.write_str(",")?;
            }
            write!(f, "{item}")?;
        }
        Ok(())
    }
}

impl std::str::FromStr for FrameRange {
    type Err = FrameRangeError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        FrameRange::parse(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn frames(s: &str) -> Vec<u64> {
        FrameRange::parse(s).unwrap().frames()
    }

    #[test]
    fn good_ranges_expand() {
        assert_eq!(frames("1-5"), vec![1, 2, 3, 4, 5]);
        assert_eq!(frames("1-100:5").len(), 20);
        assert_eq!(frames("1-100:5")[..3], [1, 6, 11]);
        assert_eq!(frames("1,3,7-20:2"), vec![1, 3, 7, 9, 11, 13, 15, 17, 19]);
        assert_eq!(frames("7"), vec![7]);
        assert_eq!(frames(" 3 - 4 , 1 "), vec![1, 3, 4]);
        assert_eq!(frames("5-5"), vec![5]);
        assert_eq!(frames("2,2,1-3"), vec![1, 2, 3]);
        assert_eq!(frames("0-0"), vec![0]);
    }

    #[test]
    fn bad_ranges_name_the_problem() {
        for (s, want) in [
            ("5-1", "downwards"),
            ("1-", "missing its end"),
            ("a", "not a non-negative integer"),
            ("1-10:0", "step 0"),
            ("", "empty"),
            ("1,,2", "empty item"),
            ("-3", "missing its start"),
            ("1-3:", "missing its step"),
            ("4:2", "no range"),
            ("1-2-3", "not a non-negative integer"),
            ("999999999999999999999", "above"),
            ("0-99999999", "more than"),
        ] {
            let e = FrameRange::parse(s).unwrap_err().to_string();
            assert!(e.contains(want), "{s:?}: {e}");
            assert!(e.contains("1-100:5"), "{e}");
        }
    }

    fn item() -> impl Strategy<Value = RangeItem> {
        prop_oneof![
            (0u64..100_000).prop_map(RangeItem::Single),
            (0u64..100_000, 0u64..1000, 1u64..50).prop_map(|(start, len, step)| RangeItem::Span {
                start,
                end: start + len,
                step
            }),
        ]
    }

    proptest! {
        #[test]
        fn round_trip(items in proptest::collection::vec(item(), 1..8)) {
            let r = FrameRange { items };
            let back = FrameRange::parse(&r.to_string()).unwrap();
            prop_assert_eq!(&back, &r);
            let f = back.frames();
            prop_assert!(f.windows(2).all(|w| w[0] < w[1]));
            for it in &r.items {
                for n in it.iter() {
                    prop_assert!(f.binary_search(&n).is_ok());
                }
            }
        }

        #[test]
        fn random_strings_never_panic(s in "\\PC{0,40}") {
            let _ = FrameRange::parse(&s);
        }

        #[test]
        fn grammar_like_strings_never_panic(s in "[0-9,:\\- ]{0,30}") {
            if let Ok(r) = FrameRange::parse(&s) {
                let _ = r.frames();
                prop_assert_eq!(FrameRange::parse(&r.to_string()).unwrap(), r);
            }
        }
    }
}

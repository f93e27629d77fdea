//! `--fields a,b,c`: names of [`FIELDS`] to a list of indices, with an error that lists the
//! valid names (the user learns them from the mistake).

use crate::telemetry::sample::field_index;
use crate::telemetry::FIELDS;

/// A bad `--fields` list; the message names the bad entry and lists every valid name.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SelectError {
    #[error("unknown field {0:?}; valid names: {names}", names = valid_names())]
    Unknown(String),
    #[error("empty field name in {0:?} (write names separated by commas, e.g. yd_m,x1_m,e_m)")]
    Empty(String),
}

/// Every field name, comma-separated, in layout order.
pub fn valid_names() -> String {
    FIELDS.iter().map(|f| f.name).collect::<Vec<_>>().join(", ")
}

/// Index of one field name.
pub fn field(name: &str) -> Result<usize, SelectError> {
    let name = name.trim();
    if name.is_empty() {
        return Err(SelectError::Empty(name.into()));
    }
    field_index(name).ok_or_else(|| SelectError::Unknown(name.into()))
}

/// Parses a comma-separated list of field names (`all` selects every field), keeping the
/// order given.
pub fn parse_fields(spec: &str) -> Result<Vec<usize>, SelectError> {
    if spec.trim() == "all" {
        return Ok((0..FIELDS.len()).collect());
    }
    spec.split(',')
        .map(|n| if n.trim().is_empty() { Err(SelectError::Empty(spec.into())) } else { field(n) })
        .collect()
}

/// The CSV header of a selection.
pub fn header(fields: &[usize]) -> String {
    fields.iter().map(|&i| FIELDS[i].name).collect::<Vec<_>>().join(",")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_map_to_indices_in_the_given_order() {
        let f = parse_fields("e_m, yd_m,cycle").unwrap();
        assert_eq!(f, vec![field_index("e_m").unwrap(), field_index("yd_m").unwrap(), 0]);
        assert_eq!(header(&f), "e_m,yd_m,cycle");
        assert_eq!(parse_fields("all").unwrap().len(), FIELDS.len());
    }

    #[test]
    fn a_bad_name_is_named_and_the_valid_ones_listed() {
        let e = parse_fields("yd_m,x1,e_m").unwrap_err().to_string();
        assert!(e.starts_with("unknown field \"x1\""), "{e}");
        for f in FIELDS {
            assert!(e.contains(f.name), "{e} lacks {}", f.name);
        }
        let e = parse_fields("yd_m,,e_m").unwrap_err().to_string();
        assert!(e.contains("empty field name in \"yd_m,,e_m\""), "{e}");
        assert!(parse_fields("").is_err());
    }
}

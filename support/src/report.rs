//! What the processes' typed JSON reports share: a reader must find every field, so that a
//! renamed or missing one is an error naming it, never a silent default.

use serde::{Deserialize, Deserializer};

/// `#[serde(deserialize_with = "support::report::required")]` on an `Option` field: `null` is
/// read as `None`, but a missing field is refused (serde reads a missing `Option` as `None`
/// unless the field has its own deserializer).
///
/// # Errors
/// The deserializer's, for a value that is not a `T` or `null`.
pub fn required<'de, D: Deserializer<'de>, T: Deserialize<'de>>(d: D) -> Result<Option<T>, D::Error> {
    Option::<T>::deserialize(d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Deserialize, PartialEq)]
    struct Report {
        #[serde(deserialize_with = "required")]
        figure: Option<u64>,
    }

    #[test]
    fn a_required_option_reads_null_as_none_and_refuses_a_missing_field_by_name() {
        assert_eq!(serde_json::from_str::<Report>(r#"{"figure":null}"#).unwrap(), Report { figure: None });
        assert_eq!(serde_json::from_str::<Report>(r#"{"figure":3}"#).unwrap(), Report { figure: Some(3) });
        let e = serde_json::from_str::<Report>("{}").unwrap_err().to_string();
        assert!(e.contains("missing field `figure`"), "{e}");
    }
}

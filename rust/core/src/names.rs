//! Names of the engine's enumerated options as the Python API spells them (`method="rk4"`,
//! `disturbance="face"`): the one list of each, with the parse error every caller reports.

/// An option with a fixed set of names.
pub trait Named: Sized + Copy + PartialEq + 'static {
    /// What the option is called in the API (`"method"`, `"disturbance"`).
    const WHAT: &'static str;
    /// Every value with its name, the default first.
    const ALL: &'static [(&'static str, Self)];

    fn name(self) -> &'static str {
        Self::ALL.iter().find(|(_, v)| *v == self).map(|(n, _)| *n).expect("every value is listed")
    }

    /// The valid names, quoted, for messages: `'rk4', 'euler'`.
    fn names() -> String {
        Self::ALL.iter().map(|(n, _)| format!("'{n}'")).collect::<Vec<_>>().join(", ")
    }

    /// Parse a name; the error names the option and lists the valid names.
    fn from_name(s: &str) -> Result<Self, String> {
        Self::ALL
            .iter()
            .find(|(n, _)| *n == s)
            .map(|(_, v)| *v)
            .ok_or_else(|| format!("unknown {} '{s}': expected one of {}", Self::WHAT, Self::names()))
    }
}

impl Named for crate::integrate::Method {
    const WHAT: &'static str = "method";
    const ALL: &'static [(&'static str, Self)] = &[("rk4", Self::Rk4), ("euler", Self::Euler), ("validated", Self::Validated)];
}

impl Named for crate::embed::DisturbanceMode {
    const WHAT: &'static str = "disturbance";
    const ALL: &'static [(&'static str, Self)] = &[("face", Self::Face), ("box", Self::Box)];
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::embed::DisturbanceMode;
    use crate::integrate::Method;

    #[test]
    fn names_round_trip_and_errors_list_them() {
        for &(n, v) in Method::ALL {
            assert_eq!((Method::from_name(n), v.name()), (Ok(v), n));
        }
        for &(n, v) in DisturbanceMode::ALL {
            assert_eq!((DisturbanceMode::from_name(n), v.name()), (Ok(v), n));
        }
        assert_eq!(Method::from_name("rk2"), Err("unknown method 'rk2': expected one of 'rk4', 'euler', 'validated'".to_string()));
        assert!(DisturbanceMode::from_name("Face").unwrap_err().contains("'face', 'box'"));
    }
}

//! The ids of a run's records. Each is the row id the store gave it; the
//! types keep a species from being passed where a terrain is meant. They
//! are serialised as the bare number (the wire and the reports' JSON are
//! unchanged) and shown as it, so `s{id}` still reads `s3`.

use std::fmt;

use serde::{Deserialize, Serialize};

macro_rules! id {
    ($(#[$doc:meta])* $name:ident) => {
        $(#[$doc])*
        #[derive(
            Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default, Serialize, Deserialize,
        )]
        #[serde(transparent)]
        pub struct $name(pub i64);

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                self.0.fmt(f)
            }
        }

        impl From<i64> for $name {
            fn from(v: i64) -> $name {
                $name(v)
            }
        }
    };
}

id!(
    /// A species (a row of `species`; its name is `s<id>`).
    SpeciesId
);
id!(
    /// A terrain of the pool (a row of `terrains`).
    TerrainId
);
id!(
    /// A job of the queue (a row of `jobs`).
    JobId
);

impl SpeciesId {
    /// Where a train job's scores name its own product, which has no id
    /// until the manager stores it.
    pub const PRODUCT: SpeciesId = SpeciesId(0);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_serialise_and_show_as_the_bare_number() {
        assert_eq!(serde_json::to_string(&SpeciesId(3)).unwrap(), "3");
        assert_eq!(
            serde_json::from_str::<TerrainId>("7").unwrap(),
            TerrainId(7)
        );
        assert_eq!(format!("s{}", SpeciesId(3)), "s3");
    }
}

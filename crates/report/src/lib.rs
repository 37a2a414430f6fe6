//! What a run leaves for a reader, read from its store (and, for a sweep,
//! the children's training logs): never part of the control plane, so a
//! figure can change without rebuilding the manager or the workers.
//!
//! * [`evolution`]: an evolution's `report/` (the pedigree as DOT / SVG /
//!   JSON, the score matrix as CSV and heatmap, ANNECS, `summary.md`, the
//!   best species' recorded episodes) and `pedigree tree`'s renderings.
//! * [`sweep`]: a sweep's figures (Fig. 2 and Fig. 3 analogues), tables and
//!   `summary.md`, with the pedigree files beside them.
//! * [`lifelong`]: an evolution generation by generation: the best union
//!   with intervals, ANNECS, the hardest terrain, each child's margin over
//!   its better parent.
//! * [`claims`]: the paper's claims judged on one family, shown or not.
//! * [`compare`]: two runs' scores side by side (`pedigree compare`).
//! * [`page`]: `report/index.html`, the page that ties a report together.
//! * [`along`]: one run's checkpoints scored in turn, as a plot
//!   (`pedigree eval --all-checkpoints --plot`).

pub mod along;
pub mod claims;
pub mod compare;
pub mod evolution;
pub mod lifelong;
pub mod page;
pub mod sweep;

//! The library half of the `hmmlfm` command line: the trajectory readers (CSV and CMU Acclaim
//! AMC/ASF), the model-file reader, and the writers of the result files (SPEC §7).
//!
//! Nothing here prints: readers return their warnings as data and the binary
//! (`crates/cli/main.rs`) renders them. Every error is a [`CliError`] whose message names the
//! file and, where there is one, the line or field, and which knows its exit code.
//!
//! # Examples
//! Read a small CSV trajectory from memory:
//! ```
//! use hmmlfm::input::csv::parse_csv;
//! let text = b"time,knee,elbow\n0.0,1.5,2\n0.5,1.25,2.5\n1.0,1,3\n";
//! let seqs = parse_csv("walk.csv", text, None)?;
//! assert_eq!(seqs.len(), 1);
//! assert_eq!(seqs[0].outputs, ["knee", "elbow"]);
//! assert_eq!(seqs[0].values, [1.5, 2.0, 1.25, 2.5, 1.0, 3.0]);
//! # Ok::<(), hmmlfm::CliError>(())
//! ```

pub mod error;
pub mod input;
pub mod model_file;
pub mod output;

pub use error::{CliError, ErrorKind};

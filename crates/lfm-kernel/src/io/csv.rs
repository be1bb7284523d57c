//! The trajectory CSV reader (`docs/format.md`).
//!
//! A header row names the columns; then one row per frame. The reserved columns are
//! `sequence` (splits the rows into sequences; the rows of one sequence must be contiguous),
//! `frame` (optional integer frame numbers, increasing by one within a sequence), `time`
//! (optional times, strictly increasing; see [`crate::io::check_uniform`]), `state` (ground
//! truth written by `hmmlfm sample`, never an output) and `segment` (ignored). Every other
//! column is an output unless a selection names the outputs. Cells are trimmed; empty cells,
//! text, NaN and infinities are errors naming the line and the column.

use std::collections::HashMap;

use super::RawSequence;
use super::ReadError;

/// The reserved column names.
pub const RESERVED: [&str; 5] = ["sequence", "frame", "time", "state", "segment"];

fn csv_error(file: &str, e: &csv::Error) -> ReadError {
    let line = e.position().map(csv::Position::line);
    let what = match e.kind() {
        csv::ErrorKind::Utf8 { err, .. } => {
            format!("not UTF-8 text (field {}: {err})", err.field() + 1)
        }
        csv::ErrorKind::Io(io) => format!("cannot read: {io}"),
        _ => format!("malformed CSV: {e}"),
    };
    match line {
        Some(l) => ReadError::at_line(file, l, what),
        None => ReadError::in_file(file, what),
    }
}

/// The separator of a CSV file: `,`, unless the header line has none and has `;` or tabs
/// (files written by spreadsheets in some locales, or as TSV), then the more frequent of those.
fn sniff_delimiter(bytes: &[u8]) -> u8 {
    let header = bytes.split(|&b| b == b'\n').next().unwrap_or_default();
    let count = |c: u8| header.iter().filter(|&&b| b == c).count();
    match (count(b','), count(b';'), count(b'\t')) {
        (0, semi, tab) if semi > 0 || tab > 0 => {
            if tab > semi {
                b'\t'
            } else {
                b';'
            }
        }
        _ => b',',
    }
}

/// An output's cell: a finite number, or a missing value (`NaN`) for an empty cell or `NaN`
/// (any case; `docs/model.md`, *Missing values*).
fn parse_value(file: &str, line: u64, column: &str, cell: &str) -> Result<f64, ReadError> {
    if cell.is_empty() || cell.eq_ignore_ascii_case("nan") {
        return Ok(f64::NAN);
    }
    parse_number(file, line, column, cell)
}

fn parse_number(file: &str, line: u64, column: &str, cell: &str) -> Result<f64, ReadError> {
    if cell.is_empty() {
        return Err(ReadError::at_line(
            file,
            line,
            format!("column {column:?} is empty; expected a number"),
        ));
    }
    let v: f64 = cell.parse().map_err(|_| {
        let hint = if cell.contains(';') || cell.contains('\t') {
            "; the row seems to separate values with `;` or tabs, unlike the header"
        } else if cell.contains(',') {
            "; decimal commas are not read: write 1.5, not 1,5"
        } else {
            ""
        };
        ReadError::at_line(
            file,
            line,
            format!("column {column:?}: {cell:?} is not a number{hint}"),
        )
    })?;
    if !v.is_finite() {
        return Err(ReadError::at_line(
            file,
            line,
            format!("column {column:?}: {cell} is not a finite number"),
        ));
    }
    Ok(v)
}

/// Parses a trajectory CSV held in memory. `file` is the name used in messages; `selection`
/// names the output columns (default: every column that is not reserved). Returns one
/// [`RawSequence`] per value of the `sequence` column (one in all without it), in order.
///
/// # Errors
/// An empty file, a header without data rows, empty, duplicate or unknown column names,
/// ragged rows, cells that are not finite numbers, non-contiguous sequences, frame numbers
/// that do not increase by one, and times that do not increase. Every message names the file
/// and, for a cell, its line and column.
pub fn parse_csv(
    file: &str,
    bytes: &[u8],
    selection: Option<&[String]>,
) -> Result<Vec<RawSequence>, ReadError> {
    let delimiter = sniff_delimiter(bytes);
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(true)
        .delimiter(delimiter)
        .flexible(true)
        .trim(csv::Trim::All)
        .from_reader(bytes);
    let header: Vec<String> = reader
        .headers()
        .map_err(|e| csv_error(file, &e))?
        .iter()
        .map(str::to_string)
        .collect();
    if header.is_empty() || (header.len() == 1 && header[0].is_empty()) {
        return Err(ReadError::in_file(
            file,
            "empty file; expected a header row naming the columns (e.g. `time,knee,elbow`)",
        ));
    }
    let mut index: HashMap<&str, usize> = HashMap::new();
    for (i, name) in header.iter().enumerate() {
        if name.is_empty() {
            return Err(ReadError::at_line(
                file,
                1,
                format!("column {} of the header has no name", i + 1),
            ));
        }
        if index.insert(name.as_str(), i).is_some() {
            return Err(ReadError::at_line(
                file,
                1,
                format!("column {name:?} appears twice in the header"),
            ));
        }
    }
    let output_cols: Vec<usize> = match selection {
        Some(sel) => {
            let mut cols = Vec::with_capacity(sel.len());
            for (i, name) in sel.iter().enumerate() {
                if sel[..i].contains(name) {
                    return Err(ReadError::usage(format!(
                        "{file}: column {name:?} is selected twice"
                    )));
                }
                if RESERVED.contains(&name.as_str()) {
                    return Err(ReadError::usage(format!(
                        "{file}: column {name:?} is reserved ({}) and cannot be an output",
                        RESERVED.join(", ")
                    )));
                }
                match index.get(name.as_str()) {
                    Some(&i) => cols.push(i),
                    None => {
                        let available: Vec<&str> = header
                            .iter()
                            .map(String::as_str)
                            .filter(|h| !RESERVED.contains(h))
                            .collect();
                        return Err(ReadError::in_file(
                            file,
                            format!(
                                "no column {name:?}{} (output columns in the file: {})",
                                super::did_you_mean(name, available.iter().copied()),
                                available.join(", ")
                            ),
                        ));
                    }
                }
            }
            cols
        }
        None => (0..header.len())
            .filter(|&i| !RESERVED.contains(&header[i].as_str()))
            .collect(),
    };
    if output_cols.is_empty() {
        return Err(ReadError::in_file(
            file,
            format!(
                "no output columns: the header has only reserved columns ({})",
                RESERVED.join(", ")
            ),
        ));
    }
    let outputs: Vec<String> = output_cols.iter().map(|&i| header[i].clone()).collect();
    let seq_col = index.get("sequence").copied();
    let frame_col = index.get("frame").copied();
    let time_col = index.get("time").copied();

    let mut sequences: Vec<RawSequence> = Vec::new();
    let mut seen: HashMap<String, usize> = HashMap::new();
    let mut last_frame: Option<i64> = None;
    let mut record = csv::StringRecord::new();
    loop {
        match reader.read_record(&mut record) {
            Ok(true) => {}
            Ok(false) => break,
            Err(e) => return Err(csv_error(file, &e)),
        }
        let line = record.position().map_or(0, csv::Position::line);
        if record.len() != header.len() {
            let other = record.iter().any(|c| c.contains(';') || c.contains('\t'));
            return Err(ReadError::at_line(
                file,
                line,
                format!(
                    "row has {} field{}, the header has {}{}",
                    record.len(),
                    if record.len() == 1 { "" } else { "s" },
                    header.len(),
                    if other {
                        "; the row seems to separate values with `;` or tabs, unlike the \
                         header"
                    } else {
                        ""
                    }
                ),
            ));
        }
        let id = seq_col.map(|c| record[c].to_string());
        let start_new = match (&id, sequences.last()) {
            (_, None) => true,
            (Some(id), Some(cur)) => cur.id.as_deref() != Some(id.as_str()),
            (None, Some(_)) => false,
        };
        if start_new {
            if let Some(id) = &id {
                if id.is_empty() {
                    return Err(ReadError::at_line(
                        file,
                        line,
                        "column \"sequence\" is empty; expected a sequence name",
                    ));
                }
                if seen.contains_key(id) {
                    return Err(ReadError::at_line(
                        file,
                        line,
                        format!(
                            "sequence {id:?} appears again after other sequences; \
                             the rows of one sequence must be contiguous"
                        ),
                    ));
                }
                seen.insert(id.clone(), sequences.len());
            }
            sequences.push(RawSequence {
                id,
                outputs: outputs.clone(),
                values: Vec::new(),
                times: time_col.map(|_| Vec::new()),
                frame_lines: Vec::new(),
            });
            last_frame = None;
        }
        let seq = sequences.last_mut().expect("a sequence was started");
        if let Some(c) = frame_col {
            let cell = &record[c];
            let f: i64 = cell.parse().map_err(|_| {
                ReadError::at_line(
                    file,
                    line,
                    format!("column \"frame\": {cell:?} is not an integer frame number"),
                )
            })?;
            if let Some(prev) = last_frame
                && Some(f) != prev.checked_add(1)
            {
                return Err(ReadError::at_line(
                    file,
                    line,
                    format!(
                        "frame {f} follows frame {prev}; frames must increase by one \
                         (frames are equally spaced)"
                    ),
                ));
            }
            last_frame = Some(f);
        }
        if let (Some(c), Some(times)) = (time_col, seq.times.as_mut()) {
            let t = parse_number(file, line, "time", &record[c])?;
            if let Some(&prev) = times.last()
                && t <= prev
            {
                return Err(ReadError::at_line(
                    file,
                    line,
                    format!("time {t} does not exceed the previous time {prev}"),
                ));
            }
            times.push(t);
        }
        for (&c, name) in output_cols.iter().zip(&outputs) {
            seq.values.push(parse_value(file, line, name, &record[c])?);
        }
        seq.frame_lines.push(line);
    }
    if sequences.is_empty() {
        return Err(ReadError::in_file(
            file,
            "no data rows after the header; expected one row per frame",
        ));
    }
    Ok(sequences)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reserved_columns_split_and_are_not_outputs() {
        let text = b"sequence,frame,state,a,b\nx,0,1,1,2\nx,1,1,3,4\ny,0,0,5,6\n";
        let s = parse_csv("f.csv", text, None).unwrap();
        assert_eq!(s.len(), 2);
        assert_eq!(s[0].id.as_deref(), Some("x"));
        assert_eq!(s[0].outputs, ["a", "b"]);
        assert_eq!(s[0].values, [1.0, 2.0, 3.0, 4.0]);
        assert_eq!(s[1].values, [5.0, 6.0]);
        assert_eq!(s[1].frame_lines, [4]);
    }

    #[test]
    fn selection_orders_outputs() {
        let text = b"a,b,c\n1,2,3\n";
        let sel = vec!["c".to_string(), "a".to_string()];
        let s = parse_csv("f.csv", text, Some(&sel)).unwrap();
        assert_eq!(s[0].values, [3.0, 1.0]);
        let bad = vec!["z".to_string()];
        let e = parse_csv("f.csv", text, Some(&bad)).unwrap_err();
        assert!(e.message().contains("no column \"z\""), "{e}");
    }

    #[test]
    fn errors_name_file_line_and_column() {
        let cases: [(&[u8], &str); 8] = [
            (b"", "f.csv: empty file"),
            (b"a,b\n", "f.csv: no data rows"),
            (
                b"a,b\n1,2\n1,x\n",
                "f.csv:3: column \"b\": \"x\" is not a number",
            ),
            (
                b"a,b\n1,inf\n",
                "f.csv:2: column \"b\": inf is not a finite number",
            ),
            (
                b"a,b\n1,2\n1\n",
                "f.csv:3: row has 1 field, the header has 2",
            ),
            (b"a,a\n1,2\n", "f.csv:1: column \"a\" appears twice"),
            (b"frame,a\n0,1\n2,1\n", "f.csv:3: frame 2 follows frame 0"),
            (
                b"sequence,a\nx,1\ny,1\nx,2\n",
                "f.csv:4: sequence \"x\" appears again",
            ),
        ];
        for (text, want) in cases {
            let e = parse_csv("f.csv", text, None).unwrap_err();
            assert!(e.message().starts_with(want), "{e} (wanted {want})");
        }
    }

    #[test]
    fn empty_cells_and_nan_are_missing_values_but_not_in_the_time_column() {
        let s = parse_csv("f.csv", b"a,b\n1,\n,NaN\nnan,2\n", None).unwrap();
        let v = &s[0].values;
        assert_eq!(v.len(), 6);
        assert_eq!((v[0], v[5]), (1.0, 2.0));
        assert!([v[1], v[2], v[3], v[4]].iter().all(|x| x.is_nan()));
        let e = parse_csv("f.csv", b"time,a\n0,1\n,2\n", None).unwrap_err();
        assert!(
            e.to_string().contains("f.csv:3: column \"time\" is empty"),
            "{e}"
        );
        let e = parse_csv("f.csv", b"a\n-inf\n", None).unwrap_err();
        assert!(e.to_string().contains("-inf is not a finite number"), "{e}");
    }

    #[test]
    fn semicolons_and_tabs_are_detected_and_decimal_commas_explained() {
        for text in [&b"a;b\n1;2\n3;4\n"[..], b"a\tb\n1\t2\n3\t4\n"] {
            let s = parse_csv("f.csv", text, None).unwrap();
            assert_eq!(s[0].outputs, ["a", "b"]);
            assert_eq!(s[0].values, [1.0, 2.0, 3.0, 4.0]);
        }
        let e = parse_csv("f.csv", b"a;b\n1,5;2\n", None).unwrap_err();
        assert!(e.message().contains("decimal commas"), "{e}");
        let e = parse_csv("f.csv", b"a,b\n1;2;3\n", None).unwrap_err();
        assert!(
            e.message().contains("`;` or tabs, unlike the header"),
            "{e}"
        );
    }

    #[test]
    fn a_column_selected_twice_is_refused() {
        let sel = vec!["a".to_string(), "a".to_string()];
        let e = parse_csv("f.csv", b"a,b\n1,2\n", Some(&sel)).unwrap_err();
        assert!(e.message().contains("\"a\" is selected twice"), "{e}");
    }

    #[test]
    fn a_misspelt_column_gets_a_suggestion() {
        let text = b"knee,elbow\n1,2\n";
        let e = parse_csv("f.csv", text, Some(&["elbw".to_string()])).unwrap_err();
        assert!(e.message().contains("did you mean \"elbow\"?"), "{e}");
        let e = parse_csv("f.csv", text, Some(&["hip".to_string()])).unwrap_err();
        assert!(!e.message().contains("did you mean"), "{e}");
    }
}

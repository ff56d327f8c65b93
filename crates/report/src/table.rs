//! The simulator's CSV files: a header line, then one comma-separated row per line. Columns are found
//! by name, so a file may carry more columns than the report reads, in any order.

use std::path::{Path, PathBuf};

use crate::ReportError;

/// One CSV file, read whole and split into cells once; a cell's number is parsed on demand, column
/// by column (a column read no longer splits every row again: the report reads a dozen columns of
/// files with tens of thousands of rows).
#[derive(Debug)]
pub(crate) struct Table {
    path: PathBuf,
    header: Vec<String>,
    /// The 1-based line number in the file of each data row, blank lines left out.
    lines: Vec<usize>,
    /// Every data cell's trimmed text, row after row, concatenated.
    cells: String,
    /// The end of each cell in `cells`, row-major (`header.len()` a row); a cell starts where the
    /// one before it ends.
    ends: Vec<usize>,
}

impl Table {
    /// Reads `dir/name`. A file with no header line at all reads as a table with no columns (so the
    /// first column asked for is reported missing).
    pub(crate) fn read(dir: &Path, name: &str) -> Result<Self, ReportError> {
        let path = dir.join(name);
        let text = std::fs::read_to_string(&path).map_err(|source| ReportError::Io {
            path: path.clone(),
            source,
        })?;
        Self::parse(path, &text)
    }

    /// Splits `text` into the header and the data rows, checking every row has the header's width.
    pub(crate) fn parse(path: PathBuf, text: &str) -> Result<Self, ReportError> {
        let mut lines = text
            .lines()
            .enumerate()
            .map(|(i, l)| (i + 1, l.trim_end_matches('\r')))
            .filter(|(_, l)| !l.trim().is_empty());
        let header: Vec<String> = match lines.next() {
            Some((_, h)) => h.split(',').map(|c| c.trim().to_owned()).collect(),
            None => Vec::new(),
        };
        let (mut row_lines, mut cells, mut ends) = (Vec::new(), String::new(), Vec::new());
        for (line, l) in lines {
            let found = l.split(',').count();
            if found != header.len() {
                return Err(ReportError::RaggedRow {
                    file: path,
                    line,
                    expected: header.len(),
                    found,
                });
            }
            for cell in l.split(',') {
                cells.push_str(cell.trim());
                ends.push(cells.len());
            }
            row_lines.push(line);
        }
        Ok(Self {
            path,
            header,
            lines: row_lines,
            cells,
            ends,
        })
    }

    /// The file's path, for error messages.
    pub(crate) fn path(&self) -> &Path {
        &self.path
    }

    /// Number of data rows (the header not counted).
    pub(crate) fn len(&self) -> usize {
        self.lines.len()
    }

    /// The file line (1-based) of data row `row` (0-based).
    pub(crate) fn line(&self, row: usize) -> usize {
        self.lines.get(row).copied().unwrap_or(0)
    }

    /// The values of the column named `column`, one per data row.
    pub(crate) fn column(&self, column: &str) -> Result<Vec<f64>, ReportError> {
        let idx = self
            .header
            .iter()
            .position(|h| h == column)
            .ok_or_else(|| ReportError::MissingColumn {
                file: self.path.clone(),
                column: column.to_owned(),
            })?;
        let width = self.header.len();
        self.lines
            .iter()
            .enumerate()
            .map(|(row, line)| {
                // The width was checked when the file was read, so the cell exists; an absent one
                // would still be reported, as an empty number, never a panic.
                let k = row * width + idx;
                let start = match k.checked_sub(1) {
                    Some(before) => self.ends.get(before).copied().unwrap_or(0),
                    None => 0,
                };
                let end = self.ends.get(k).copied().unwrap_or(start);
                let cell = self.cells.get(start..end).unwrap_or("");
                cell.parse::<f64>().map_err(|_| ReportError::BadNumber {
                    file: self.path.clone(),
                    line: *line,
                    column: column.to_owned(),
                    text: cell.to_owned(),
                })
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn columns_are_found_by_name_and_lines_counted_from_the_header() {
        let t = Table::parse("f.csv".into(), "b,a\n1,2\n\n3,x\r\n").unwrap();
        assert_eq!(t.len(), 2);
        assert_eq!(t.column("b").unwrap(), vec![1.0, 3.0]);
        match t.column("a") {
            Err(ReportError::BadNumber {
                line, column, text, ..
            }) => {
                assert_eq!((line, column.as_str(), text.as_str()), (4, "a", "x"));
            }
            other => panic!("{other:?}"),
        }
        assert!(matches!(
            t.column("c"),
            Err(ReportError::MissingColumn { .. })
        ));
    }

    /// A column as the version that split each row again for every column read computed it.
    fn column_by_resplitting(text: &str, column: &str) -> Vec<Result<f64, String>> {
        let mut lines = text
            .lines()
            .map(|l| l.trim_end_matches('\r'))
            .filter(|l| !l.trim().is_empty());
        let header: Vec<&str> = lines
            .next()
            .unwrap_or("")
            .split(',')
            .map(str::trim)
            .collect();
        let idx = header.iter().position(|h| *h == column).unwrap_or(0);
        lines
            .map(|l| {
                let cell = l.split(',').nth(idx).unwrap_or("").trim();
                cell.parse::<f64>().map_err(|_| cell.to_owned())
            })
            .collect()
    }

    #[test]
    fn columns_split_once_equal_columns_resplit_per_read_cell_for_cell() {
        let mut text = String::from(" t_s ,x,  y\r,name\n");
        for i in 0..500u32 {
            let cells = [
                format!("{}", f64::from(i) * 0.1),
                format!(" {:e} ", f64::from(i).sin()),
                if i % 7 == 0 {
                    " ".into()
                } else {
                    format!("-{i}.5\r")
                },
                if i % 11 == 0 {
                    "nan".into()
                } else {
                    "x1".into()
                },
            ];
            text.push_str(&cells.join(","));
            text.push_str(if i % 3 == 0 { "\r\n\n" } else { "\n" });
        }
        let t = Table::parse("f.csv".into(), &text).unwrap();
        for name in ["t_s", "x", "y", "name"] {
            let reference = column_by_resplitting(&text, name);
            match t.column(name) {
                Ok(values) => {
                    let expected: Vec<u64> = reference
                        .iter()
                        .map(|v| v.clone().map_or(0, f64::to_bits))
                        .collect();
                    assert!(reference.iter().all(Result::is_ok), "{name}");
                    let got: Vec<u64> = values.iter().map(|v| v.to_bits()).collect();
                    assert_eq!(got, expected, "{name}");
                }
                Err(ReportError::BadNumber {
                    line, text: cell, ..
                }) => {
                    let first = reference.iter().position(Result::is_err).unwrap();
                    assert_eq!(Err(cell), reference[first].clone().map(|_| ()), "{name}");
                    assert_eq!(line, t.line(first), "{name}");
                }
                Err(e) => panic!("{name}: {e:?}"),
            }
        }
    }

    #[test]
    fn an_empty_file_has_no_columns_and_a_short_row_is_refused() {
        let t = Table::parse("e.csv".into(), "").unwrap();
        assert!(matches!(
            t.column("t"),
            Err(ReportError::MissingColumn { .. })
        ));
        assert!(matches!(
            Table::parse("r.csv".into(), "a,b\n1\n"),
            Err(ReportError::RaggedRow {
                line: 2,
                expected: 2,
                found: 1,
                ..
            })
        ));
    }
}

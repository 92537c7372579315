//! The paper's Table I layout: one row per method, one column per metric, each cell
//! `mean (std)`.

use super::metrics::Metric;
use super::runner::MetricStats;

/// One row of the table.
pub struct Row<'a> {
    pub name: &'a str,
    pub stats: &'a MetricStats,
}

fn header(metric: Metric) -> String {
    let arrow = if metric.higher_is_better() {
        "↑"
    } else {
        "↓"
    };
    format!("{} {arrow}", metric.label())
}

fn cell(stats: &MetricStats, metric: Metric) -> String {
    let s = stats.summary(metric);
    // ScanMatch lives in [0, 1]; the distances are in pixels (or edits).
    let digits = if metric == Metric::ScanMatch { 3 } else { 2 };
    format!("{:.digits$} ({:.digits$})", s.mean, s.std)
}

fn grid(rows: &[Row<'_>]) -> (Vec<String>, Vec<Vec<String>>) {
    let mut head = vec!["Method".to_string()];
    head.extend(Metric::ALL.iter().map(|&m| header(m)));
    let body = rows
        .iter()
        .map(|row| {
            let mut cells = vec![format!("{} ({} pairs)", row.name, row.stats.pairs())];
            cells.extend(Metric::ALL.iter().map(|&m| cell(row.stats, m)));
            cells
        })
        .collect();
    (head, body)
}

/// A plain-text table with aligned columns.
pub fn render_text(rows: &[Row<'_>]) -> String {
    let (head, body) = grid(rows);
    let widths: Vec<usize> = (0..head.len())
        .map(|c| {
            std::iter::once(&head)
                .chain(&body)
                .map(|r| r[c].chars().count())
                .max()
                .unwrap_or(0)
        })
        .collect();
    let line = |cells: &[String]| {
        let padded: Vec<String> = cells
            .iter()
            .zip(&widths)
            .map(|(c, &w)| format!("{c}{}", " ".repeat(w - c.chars().count())))
            .collect();
        padded.join("  ").trim_end().to_string()
    };
    let mut out = line(&head) + "\n";
    let rule: Vec<String> = widths.iter().map(|&w| "-".repeat(w)).collect();
    out += &(rule.join("  ") + "\n");
    for row in &body {
        out += &(line(row) + "\n");
    }
    out
}

/// A Markdown table (for the model card).
pub fn render_markdown(rows: &[Row<'_>]) -> String {
    let (head, body) = grid(rows);
    let mut out = format!("| {} |\n", head.join(" | "));
    out += &format!("|{}\n", " --- |".repeat(head.len()));
    for row in &body {
        out += &format!("| {} |\n", row.join(" | "));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::metrics::Scores;

    fn stats(levenshtein: u32, scanmatch: f64) -> MetricStats {
        let mut s = MetricStats::default();
        s.push(&Scores {
            levenshtein,
            scanmatch,
            hausdorff: 1.0,
            frechet: 2.0,
            dtw: 3.0,
            fastdtw: 4.0,
            tde: 5.0,
        });
        s
    }

    #[test]
    fn markdown_has_one_row_per_method_and_mean_std_cells() {
        let (model, human) = (stats(3, 0.5), stats(2, 0.25));
        let md = render_markdown(&[
            Row {
                name: "Centre",
                stats: &model,
            },
            Row {
                name: "Human",
                stats: &human,
            },
        ]);
        let lines: Vec<&str> = md.lines().collect();
        assert_eq!(lines.len(), 4);
        assert!(
            lines[0].starts_with("| Method | ScanMatch ↑ | Levenshtein ↓"),
            "{md}"
        );
        assert!(
            lines[2].contains("| Centre (1 pairs) | 0.500 (0.000) | 3.00 (0.00) |"),
            "{md}"
        );
        assert!(lines[3].contains("0.250 (0.000)"), "{md}");
    }

    #[test]
    fn text_columns_align() {
        let s = stats(10, 0.123);
        let text = render_text(&[Row {
            name: "A much longer name",
            stats: &s,
        }]);
        let lines: Vec<&str> = text.lines().collect();
        let column = |l: &str| l.find("ScanMatch").or_else(|| l.find("0.123"));
        assert_eq!(column(lines[0]), column(lines[2]));
    }
}

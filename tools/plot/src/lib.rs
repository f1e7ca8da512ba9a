//! Stacked time-series panels written as one PNG.
//!
//! Uses plotters' bitmap backend with the DejaVu font compiled in, so plotting works on a
//! machine without fontconfig or any installed fonts.

use std::path::Path;
use std::sync::Once;

use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

/// One line in a panel.
#[derive(Debug, Clone)]
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64)>,
}

impl Series {
    pub fn new(label: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self {
            label: label.into(),
            points,
        }
    }
}

/// One panel: shared x axis, its own y axis.
#[derive(Debug, Clone)]
pub struct Panel {
    pub title: String,
    pub y_label: String,
    pub series: Vec<Series>,
    /// Moments marked across the panel (x, label): a dashed vertical line each, labelled at
    /// its top (a run's events on its time axis).
    pub markers: Vec<(f64, String)>,
}

impl Panel {
    pub fn new(title: impl Into<String>, y_label: impl Into<String>, series: Vec<Series>) -> Self {
        Self {
            title: title.into(),
            y_label: y_label.into(),
            series,
            markers: Vec::new(),
        }
    }

    /// The panel with `markers` (those outside its x range are left out).
    #[must_use]
    pub fn with_markers(mut self, markers: Vec<(f64, String)>) -> Self {
        self.markers = markers;
        self
    }
}

#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("{file}: cannot draw the plot: {message}")]
    Draw { file: String, message: String },
    #[error("nothing to plot: {0}")]
    Empty(String),
}

static FONT: Once = Once::new();

fn ensure_font() {
    FONT.call_once(|| {
        // registering the same embedded font cannot fail in practice; if it did, text would
        // be missing from the plot, not the program
        let _ = register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular());
    });
}

const PALETTE: [RGBColor; 12] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(0, 0, 0),
    RGBColor(255, 187, 120),
];

fn range(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if lo > hi {
        return None;
    }
    let pad = ((hi - lo) * 0.05).max(1e-9);
    Some((lo - pad, hi + pad))
}

/// Writes the panels, stacked, into one PNG of the given width; each panel is `panel_height` px.
pub fn write_png(
    path: &Path,
    title: &str,
    x_label: &str,
    panels: &[Panel],
    width: u32,
    panel_height: u32,
) -> Result<(), PlotError> {
    ensure_font();
    let file = path.display().to_string();
    let err = |e: &dyn std::fmt::Display| PlotError::Draw {
        file: file.clone(),
        message: e.to_string(),
    };
    if panels.is_empty() {
        return Err(PlotError::Empty(title.to_owned()));
    }
    let height = 40 + panel_height * panels.len() as u32;
    let root = BitMapBackend::new(path, (width, height)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let (header, body) = root.split_vertically(40);
    header
        .draw(&Text::new(
            title.to_owned(),
            (10, 10),
            ("sans-serif", 22).into_font(),
        ))
        .map_err(|e| err(&e))?;
    let areas = body.split_evenly((panels.len(), 1));
    for (panel, area) in panels.iter().zip(areas.iter()) {
        let Some(x) = range(
            panel
                .series
                .iter()
                .flat_map(|s| s.points.iter().map(|p| p.0)),
        ) else {
            continue;
        };
        let Some(y) = range(
            panel
                .series
                .iter()
                .flat_map(|s| s.points.iter().map(|p| p.1)),
        ) else {
            continue;
        };
        let mut chart = ChartBuilder::on(area)
            .caption(&panel.title, ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(60)
            .build_cartesian_2d(x.0..x.1, y.0..y.1)
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(&panel.y_label)
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(|e| err(&e))?;
        for (i, s) in panel.series.iter().enumerate() {
            let color = PALETTE[i % PALETTE.len()];
            chart
                .draw_series(LineSeries::new(
                    s.points.iter().copied(),
                    color.stroke_width(2),
                ))
                .map_err(|e| err(&e))?
                .label(s.label.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 16, y)], color.stroke_width(2))
                });
        }
        let marker = RGBColor(120, 120, 120);
        // marks closer than 1 % of the axis share one line, their labels joined
        let mut marks: Vec<(f64, String)> = Vec::new();
        for (mx, label) in panel.markers.iter().filter(|m| (x.0..=x.1).contains(&m.0)) {
            match marks.last_mut() {
                Some((last, text)) if (mx - *last).abs() < 0.01 * (x.1 - x.0) => {
                    text.push_str(" / ");
                    text.push_str(label);
                }
                _ => marks.push((*mx, label.clone())),
            }
        }
        for (mx, label) in &marks {
            chart
                .draw_series(DashedLineSeries::new(
                    [(*mx, y.0), (*mx, y.1)],
                    4,
                    3,
                    marker.stroke_width(1),
                ))
                .map_err(|e| err(&e))?;
            chart
                .draw_series(std::iter::once(Text::new(
                    label.clone(),
                    (*mx, y.1),
                    ("sans-serif", 11).into_font().color(&marker),
                )))
                .map_err(|e| err(&e))?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 12))
            .draw()
            .map_err(|e| err(&e))?;
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_panel_with_markers_is_drawn_and_the_marks_are_on_it() {
        let dir = tempfile::tempdir().unwrap();
        let points: Vec<(f64, f64)> = (0..100).map(|i| (f64::from(i) * 0.1, 1.0)).collect();
        let plain = Panel::new("p", "rad", vec![Series::new("e", points.clone())]);
        let marked = plain
            .clone()
            .with_markers(vec![(5.0, "safe stop".into()), (50.0, "outside".into())]);
        let (a, b) = (dir.path().join("a.png"), dir.path().join("b.png"));
        write_png(&a, "t", "s", &[plain], 400, 200).unwrap();
        write_png(&b, "t", "s", &[marked], 400, 200).unwrap();
        let (a, b) = (std::fs::read(a).unwrap(), std::fs::read(b).unwrap());
        assert!(a.starts_with(b"\x89PNG") && b.starts_with(b"\x89PNG"));
        assert_ne!(a, b, "the marker is drawn");
    }
}

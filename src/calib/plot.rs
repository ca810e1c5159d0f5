//! SVG figures of a calibration, drawn with `plotters`' SVG backend (no fonts or system
//! libraries needed): validation-error histograms (the paper's Figures 11 and 12), the per-pose
//! residuals of a fit, and the force during a contact event (Figure 5).

use std::path::Path;

use plotters::prelude::*;

use super::CalibError;
use crate::control::Sample;
use crate::store::PoseKey;

const SIZE: (u32, u32) = (900, 540);
const COLOURS: [RGBColor; 4] = [
    RGBColor(200, 60, 40),
    RGBColor(40, 110, 200),
    RGBColor(40, 160, 80),
    RGBColor(120, 80, 160),
];

fn plot_error(path: &Path, error: impl std::fmt::Display) -> CalibError {
    CalibError::Io {
        path: path.display().to_string(),
        source: std::io::Error::other(error.to_string()),
    }
}

/// Draws the legend and writes the file.
fn finish<'a, DB: DrawingBackend + 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    root: &DrawingArea<DB, plotters::coord::Shift>,
    path: &Path,
) -> Result<(), CalibError> {
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| plot_error(path, e))?;
    root.present().map_err(|e| plot_error(path, e))
}

/// Histograms of validation errors, one panel per model, each with its own bins over its own
/// range [mm]: a calibrated model's errors are a fraction of the nominal one's, and on shared
/// bins they would all fall into the first. Each panel names its mean and maximum.
pub fn error_histogram(
    path: &Path,
    title: &str,
    series: &[(&str, &[f64])],
) -> Result<(), CalibError> {
    let bins = 25usize;
    let height = 60 + 240 * series.len().max(1) as u32;
    // Created 0600 first: the backend truncates the file and keeps its mode.
    crate::files::create(path).map_err(|source| CalibError::Io {
        path: path.display().to_string(),
        source,
    })?;
    let root = SVGBackend::new(path, (SIZE.0, height)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
    let root = root
        .titled(title, ("sans-serif", 22))
        .map_err(|e| plot_error(path, e))?;
    let panels = root.split_evenly((series.len().max(1), 1));
    for (k, ((name, errors), panel)) in series.iter().zip(&panels).enumerate() {
        let colour = COLOURS[k % COLOURS.len()];
        let max = errors.iter().copied().fold(0.0_f64, f64::max).max(1e-6);
        let mean = errors.iter().sum::<f64>() / errors.len().max(1) as f64;
        let width = max * 1.05 / bins as f64;
        let mut counts = vec![0usize; bins];
        for e in *errors {
            counts[((e / width) as usize).min(bins - 1)] += 1;
        }
        let top = counts.iter().copied().max().unwrap_or(1).max(1);
        let mut chart = ChartBuilder::on(panel)
            .caption(
                format!("{name}: mean {mean:.3} mm, max {max:.3} mm"),
                ("sans-serif", 17),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(0.0..width * bins as f64, 0usize..top + 1)
            .map_err(|e| plot_error(path, e))?;
        chart
            .configure_mesh()
            .x_desc("absolute position error (mm)")
            .y_desc("configurations")
            .draw()
            .map_err(|e| plot_error(path, e))?;
        chart
            .draw_series(counts.iter().enumerate().map(|(bin, &count)| {
                let x0 = bin as f64 * width;
                Rectangle::new([(x0, 0), (x0 + width, count)], colour.mix(0.6).filled())
            }))
            .map_err(|e| plot_error(path, e))?;
    }
    root.present().map_err(|e| plot_error(path, e))
}

/// Each pose's distance from its sphere's fitted centre [um], in recording order, one colour
/// per sphere.
pub fn residuals(path: &Path, deviations: &[(PoseKey, f64)]) -> Result<(), CalibError> {
    let top = deviations
        .iter()
        .map(|(_, d)| d * 1e3)
        .fold(0.0_f64, f64::max)
        .max(1e-3)
        * 1.1;
    // Created 0600 first: the backend truncates the file and keeps its mode.
    crate::files::create(path).map_err(|source| CalibError::Io {
        path: path.display().to_string(),
        source,
    })?;
    let root = SVGBackend::new(path, SIZE).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption("fit residuals per pose", ("sans-serif", 22))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(0..deviations.len().max(1), 0.0..top)
        .map_err(|e| plot_error(path, e))?;
    chart
        .configure_mesh()
        .x_desc("pose (sphere by sphere)")
        .y_desc("distance from the fitted centre (um)")
        .draw()
        .map_err(|e| plot_error(path, e))?;
    for (sphere, &colour) in COLOURS.iter().enumerate().take(3) {
        chart
            .draw_series(
                deviations
                    .iter()
                    .enumerate()
                    .filter(|(_, (key, _))| key.sphere == sphere)
                    .map(|(i, (_, d))| Circle::new((i, d * 1e3), 2, colour.filled())),
            )
            .map_err(|e| plot_error(path, e))?
            .label(format!("sphere {}", sphere + 1))
            .legend(move |(x, y)| Circle::new((x + 6, y), 4, colour.filled()));
    }
    finish(&mut chart, &root, path)
}

/// The TCP force along each axis, raw and averaged, during a recorded contact stream.
pub fn contact_force(path: &Path, samples: &[Sample]) -> Result<(), CalibError> {
    let (Some(first), Some(last)) = (samples.first(), samples.last()) else {
        return Err(CalibError::Data("the contact stream has no samples".into()));
    };
    let (t0, t1) = (first.time, last.time.max(first.time + 1e-3));
    let bound = samples
        .iter()
        .flat_map(|s| s.force.iter().chain(&s.filtered_force).copied())
        .fold(1.0_f64, |m, f| m.max(f.abs()))
        * 1.1;
    // Created 0600 first: the backend truncates the file and keeps its mode.
    crate::files::create(path).map_err(|source| CalibError::Io {
        path: path.display().to_string(),
        source,
    })?;
    let root = SVGBackend::new(path, SIZE).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption("force during the contact move", ("sans-serif", 22))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(55)
        .build_cartesian_2d(0.0..t1 - t0, -bound..bound)
        .map_err(|e| plot_error(path, e))?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_desc("external force at the TCP (N)")
        .draw()
        .map_err(|e| plot_error(path, e))?;
    for (axis, name) in ["x", "y", "z"].iter().enumerate() {
        let colour = COLOURS[axis];
        chart
            .draw_series(LineSeries::new(
                samples.iter().map(|s| (s.time - t0, s.force[axis])),
                colour.mix(0.35),
            ))
            .map_err(|e| plot_error(path, e))?;
        chart
            .draw_series(LineSeries::new(
                samples
                    .iter()
                    .map(|s| (s.time - t0, s.filtered_force[axis])),
                colour.stroke_width(2),
            ))
            .map_err(|e| plot_error(path, e))?
            .label(format!("{name} (20-sample average)"))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 14, y)], colour.stroke_width(2)));
    }
    finish(&mut chart, &root, path)
}

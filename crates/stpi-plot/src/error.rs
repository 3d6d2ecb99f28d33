//! What drawing or writing a picture can fail with.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// Every series was empty or had no point a panel can show, so the picture would be blank.
    #[error(
        "plot `{title}`: nothing to draw: none of its {series} series has a point with finite \
         coordinates{}",
        if *log_y { " and y > 0 (the y axis is logarithmic)" } else { "" }
    )]
    NothingToPlot {
        title: String,
        series: usize,
        log_y: bool,
    },
    /// The pixels did not make a PNG (a buffer that does not match the size).
    #[error("{}: encoding the PNG: {source}", path.display())]
    Encode {
        path: PathBuf,
        #[source]
        source: png::EncodingError,
    },
    #[error("{}: writing the PNG: {source}", path.display())]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

//! What the fuzz targets share: the bundled default model, parsed once.

use tedi_sim::model::BlobBytes;

static BLOB: BlobBytes = BlobBytes::Bundled;

/// Parsed once: the bundled blob's CRC over 780 KB would dominate every run.
pub fn model() -> &'static tedi_core::blob::Model<'static> {
    static MODEL: std::sync::OnceLock<tedi_core::blob::Model<'static>> = std::sync::OnceLock::new();
    MODEL.get_or_init(|| BLOB.parse().expect("the bundled blob parses"))
}

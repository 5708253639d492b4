//! Reading parquet files into per-column values with errors that name the file and column.

use std::path::{Path, PathBuf};

use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Float64Type, Int32Type, Int64Type};
use arrow_array::{Array, ArrayRef, RecordBatch};
use arrow_schema::DataType;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

use crate::error::DataError;

/// Reads the named columns of a parquet file (all of them when `columns` is `None`).
pub fn read_batches(path: &Path, columns: Option<&[&str]>) -> Result<Vec<RecordBatch>, DataError> {
    let parquet_err = |e: parquet::errors::ParquetError| DataError::Parquet {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let file = std::fs::File::open(path).map_err(|e| DataError::io(path, e))?;
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(parquet_err)?;
    let builder = match columns {
        Some(names) => {
            let schema = builder.parquet_schema();
            let mut roots = Vec::new();
            for name in names {
                let found = builder
                    .schema()
                    .fields()
                    .iter()
                    .position(|f| f.name() == name);
                let Some(idx) = found else {
                    return Err(DataError::Column {
                        path: path.to_path_buf(),
                        column: name.to_string(),
                        message: "missing".into(),
                    });
                };
                roots.push(idx);
            }
            let mask = parquet::arrow::ProjectionMask::roots(schema, roots);
            builder.with_projection(mask)
        }
        None => builder,
    };
    let reader = builder.with_batch_size(4096).build().map_err(parquet_err)?;
    reader
        .map(|b| {
            b.map_err(|e| DataError::Parquet {
                path: path.to_path_buf(),
                message: e.to_string(),
            })
        })
        .collect()
}

/// A column looked up in a batch, with the file it came from for error messages.
pub struct Column<'a> {
    path: &'a Path,
    name: &'a str,
    array: ArrayRef,
}

impl<'a> Column<'a> {
    /// Finds `name` in `batch`.
    pub fn get(batch: &RecordBatch, path: &'a Path, name: &'a str) -> Result<Self, DataError> {
        let array = batch
            .column_by_name(name)
            .cloned()
            .ok_or_else(|| DataError::Column {
                path: path.to_path_buf(),
                column: name.to_string(),
                message: "missing".into(),
            })?;
        Ok(Self { path, name, array })
    }

    fn err(&self, message: impl Into<String>) -> DataError {
        DataError::Column {
            path: PathBuf::from(self.path),
            column: self.name.to_string(),
            message: message.into(),
        }
    }

    /// Integer values (int32 or int64).
    pub fn i64s(&self) -> Result<Vec<i64>, DataError> {
        match self.array.data_type() {
            DataType::Int64 => Ok(self.array.as_primitive::<Int64Type>().values().to_vec()),
            DataType::Int32 => Ok(self
                .array
                .as_primitive::<Int32Type>()
                .values()
                .iter()
                .map(|v| *v as i64)
                .collect()),
            other => Err(self.err(format!("expected integers, found {other}"))),
        }
    }

    /// String values.
    pub fn strings(&self) -> Result<Vec<String>, DataError> {
        match self.array.data_type() {
            DataType::Utf8 => Ok(self
                .array
                .as_string::<i32>()
                .iter()
                .map(|s| s.unwrap_or("").to_string())
                .collect()),
            DataType::LargeUtf8 => Ok(self
                .array
                .as_string::<i64>()
                .iter()
                .map(|s| s.unwrap_or("").to_string())
                .collect()),
            other => Err(self.err(format!("expected strings, found {other}"))),
        }
    }

    /// Lists of strings (one list per row).
    pub fn string_lists(&self) -> Result<Vec<Vec<String>>, DataError> {
        let DataType::List(_) = self.array.data_type() else {
            return Err(self.err(format!(
                "expected a list of strings, found {}",
                self.array.data_type()
            )));
        };
        let list = self.array.as_list::<i32>();
        (0..list.len())
            .map(|i| {
                let values = list.value(i);
                let inner = Column {
                    path: self.path,
                    name: self.name,
                    array: values,
                };
                inner.strings()
            })
            .collect()
    }

    /// Numeric rows as f64: a scalar column gives rows of width 1, a fixed-size or variable
    /// list column its elements. Returns (width, row-major values).
    pub fn numeric_rows(&self) -> Result<(usize, Vec<f64>), DataError> {
        let rows = self.array.len();
        let (width, flat): (usize, ArrayRef) = match self.array.data_type() {
            DataType::FixedSizeList(_, n) => (
                *n as usize,
                self.array.as_fixed_size_list().values().clone(),
            ),
            DataType::List(_) => {
                let list = self.array.as_list::<i32>();
                let width = if rows == 0 {
                    0
                } else {
                    list.value_length(0) as usize
                };
                if (0..rows).any(|i| list.value_length(i) as usize != width) {
                    return Err(self.err("rows of different lengths"));
                }
                (width, list.values().clone())
            }
            _ => (1, self.array.clone()),
        };
        let values: Vec<f64> = match flat.data_type() {
            DataType::Float32 => flat
                .as_primitive::<Float32Type>()
                .values()
                .iter()
                .map(|v| *v as f64)
                .collect(),
            DataType::Float64 => flat.as_primitive::<Float64Type>().values().to_vec(),
            DataType::Int64 => flat
                .as_primitive::<Int64Type>()
                .values()
                .iter()
                .map(|v| *v as f64)
                .collect(),
            DataType::Int32 => flat
                .as_primitive::<Int32Type>()
                .values()
                .iter()
                .map(|v| *v as f64)
                .collect(),
            DataType::Boolean => flat
                .as_boolean()
                .iter()
                .map(|b| b.unwrap_or(false) as u8 as f64)
                .collect(),
            other => return Err(self.err(format!("expected numbers, found {other}"))),
        };
        if values.len() != rows * width {
            return Err(self.err("null entries or a ragged list"));
        }
        Ok((width, values))
    }

    /// Encoded image bytes of an image column stored as `struct {bytes, path}`.
    pub fn image_bytes(&self) -> Result<Vec<Vec<u8>>, DataError> {
        let DataType::Struct(_) = self.array.data_type() else {
            return Err(self.err(format!(
                "expected struct {{bytes, path}}, found {}",
                self.array.data_type()
            )));
        };
        let s = self.array.as_struct();
        let bytes = s.column_by_name("bytes").ok_or_else(|| {
            self.err("image struct has no `bytes` field (images stored as paths are not supported)")
        })?;
        let bin = bytes
            .as_binary_opt::<i32>()
            .ok_or_else(|| self.err("`bytes` is not binary"))?;
        (0..bin.len())
            .map(|i| {
                if bin.is_null(i) {
                    Err(self.err(format!("row {i}: no image bytes")))
                } else {
                    Ok(bin.value(i).to_vec())
                }
            })
            .collect()
    }
}

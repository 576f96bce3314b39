//! The BLOB columns of `database.db`: little-endian arrays of `f32`, `f64`, `u32` or `u8`.
//!
//! COLMAP writes every matrix (keypoints, descriptors, matches, camera parameters, F/E/H, poses) as the raw
//! bytes of a row-major Eigen matrix on a little-endian machine (`database.cc`/`database_sqlite.cc`,
//! `WriteDynamicMatrixBlob`/`WriteStaticMatrixBlob`), with `rows`/`cols` in their own INTEGER columns for the
//! dynamic ones. COLMAP itself `CHECK`s `rows * cols * sizeof(T) == bytes` before its `memcpy`; here the same
//! check gives an error instead of an abort, and the size is computed with checked arithmetic so an absurd
//! `rows` cannot overflow or allocate.

use rusqlite::types::ValueRef;

/// A scalar type stored little-endian in a BLOB.
pub(crate) trait LeScalar: Copy {
    /// Bytes per element.
    const SIZE: usize;
    /// Decodes one element from exactly `SIZE` bytes.
    fn from_le(bytes: &[u8]) -> Self;
    /// Appends the element's little-endian bytes.
    fn push_le(self, out: &mut Vec<u8>);
}

macro_rules! le_scalar {
    ($t:ty, $n:expr) => {
        impl LeScalar for $t {
            const SIZE: usize = $n;
            fn from_le(bytes: &[u8]) -> Self {
                let mut a = [0u8; $n];
                a.copy_from_slice(bytes);
                <$t>::from_le_bytes(a)
            }
            fn push_le(self, out: &mut Vec<u8>) {
                out.extend_from_slice(&self.to_le_bytes());
            }
        }
    };
}
le_scalar!(f32, 4);
le_scalar!(f64, 8);
le_scalar!(u32, 4);
le_scalar!(u8, 1);

/// `(rows, cols, expected byte length)` from the INTEGER columns, or why they are impossible.
pub(crate) fn matrix_shape(
    rows: i64,
    cols: i64,
    elem_size: usize,
) -> Result<(usize, usize, usize), String> {
    let r = usize::try_from(rows).map_err(|_| format!("rows = {rows} is negative"))?;
    let c = usize::try_from(cols).map_err(|_| format!("cols = {cols} is negative"))?;
    let len = r
        .checked_mul(c)
        .and_then(|n| n.checked_mul(elem_size))
        .ok_or_else(|| {
            format!("rows × cols × {elem_size} bytes = {rows} × {cols} × {elem_size} overflows")
        })?;
    Ok((r, c, len))
}

/// The bytes of a BLOB column; NULL reads as empty (COLMAP binds an empty matrix as a NULL or empty blob).
pub(crate) fn blob_bytes<'a>(value: ValueRef<'a>, column: &str) -> Result<&'a [u8], String> {
    match value {
        ValueRef::Blob(b) => Ok(b),
        ValueRef::Null => Ok(&[]),
        ValueRef::Integer(_) => Err(format!("column {column} holds an INTEGER, not a BLOB")),
        ValueRef::Real(_) => Err(format!("column {column} holds a REAL, not a BLOB")),
        ValueRef::Text(_) => Err(format!("column {column} holds TEXT, not a BLOB")),
    }
}

/// Decodes a dynamic matrix of `rows × cols` elements after checking the blob has exactly that many bytes.
pub(crate) fn matrix_from_blob<T: LeScalar>(
    bytes: &[u8],
    rows: i64,
    cols: i64,
) -> Result<(usize, usize, Vec<T>), String> {
    let (r, c, len) = matrix_shape(rows, cols, T::SIZE)?;
    if bytes.len() != len {
        return Err(format!(
            "rows × cols × {} bytes = {rows} × {cols} × {} = {len} bytes expected, the blob has {} bytes",
            T::SIZE,
            T::SIZE,
            bytes.len()
        ));
    }
    Ok((r, c, elems_from_bytes(bytes)))
}

/// Decodes a whole blob whose length must be a multiple of the element size.
pub(crate) fn elems_from_bytes<T: LeScalar>(bytes: &[u8]) -> Vec<T> {
    bytes.chunks_exact(T::SIZE).map(T::from_le).collect()
}

/// A fixed-size array (a pose, a 3×3 matrix, a position): NULL or an empty blob is `None`, anything but
/// exactly `N` elements is an error.
pub(crate) fn fixed_from_blob<const N: usize>(
    value: ValueRef<'_>,
    column: &str,
) -> Result<Option<[f64; N]>, String> {
    let bytes = blob_bytes(value, column)?;
    if bytes.is_empty() {
        return Ok(None);
    }
    if bytes.len() != N * 8 {
        return Err(format!(
            "column {column}: {N} × 8 = {} bytes expected, the blob has {} bytes",
            N * 8,
            bytes.len()
        ));
    }
    let mut out = [0.0; N];
    for (o, chunk) in out.iter_mut().zip(bytes.chunks_exact(8)) {
        *o = f64::from_le(chunk);
    }
    Ok(Some(out))
}

/// The little-endian bytes of a slice of scalars.
pub(crate) fn blob_from_elems<T: LeScalar>(values: &[T]) -> Vec<u8> {
    let mut out = Vec::with_capacity(values.len() * T::SIZE);
    for &v in values {
        v.push_le(&mut out);
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn shape_rejects_negative_and_overflow() {
        assert!(matrix_shape(-1, 2, 4).is_err());
        assert!(matrix_shape(2, -1, 4).is_err());
        assert!(matrix_shape(i64::MAX, i64::MAX, 4).is_err());
        assert_eq!(matrix_shape(3, 2, 4).unwrap(), (3, 2, 24));
    }

    #[test]
    fn wrong_length_is_an_error_naming_sizes() {
        let bytes = blob_from_elems(&[1.0f32, 2.0, 3.0]);
        let err = matrix_from_blob::<f32>(&bytes, 2, 2).unwrap_err();
        assert!(err.contains("16 bytes expected"), "{err}");
        assert!(err.contains("12 bytes"), "{err}");
        // A huge claimed row count fails on the size check, without allocating.
        assert!(matrix_from_blob::<f32>(&bytes, 1 << 40, 2).is_err());
    }

    #[test]
    fn fixed_blob_null_empty_and_wrong_size() {
        assert_eq!(fixed_from_blob::<3>(ValueRef::Null, "x").unwrap(), None);
        assert_eq!(
            fixed_from_blob::<3>(ValueRef::Blob(&[]), "x").unwrap(),
            None
        );
        let b = blob_from_elems(&[1.0f64, 2.0, 3.0]);
        assert_eq!(
            fixed_from_blob::<3>(ValueRef::Blob(&b), "x").unwrap(),
            Some([1.0, 2.0, 3.0])
        );
        assert!(fixed_from_blob::<4>(ValueRef::Blob(&b), "x").is_err());
        assert!(fixed_from_blob::<3>(ValueRef::Integer(1), "x").is_err());
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]
        #[test]
        fn f32_matrix_round_trip(values in proptest::collection::vec(any::<f32>(), 0..64), cols in 1usize..8) {
            let rows = values.len() / cols;
            let values = &values[..rows * cols];
            let bytes = blob_from_elems(values);
            let (r, c, back) = matrix_from_blob::<f32>(&bytes, rows as i64, cols as i64).unwrap();
            prop_assert_eq!((r, c), (rows, cols));
            prop_assert_eq!(blob_from_elems(&back), bytes);
        }

        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..64), rows in any::<i64>(), cols in any::<i64>()) {
            let _ = matrix_from_blob::<u32>(&bytes, rows, cols);
            let _ = matrix_from_blob::<u8>(&bytes, rows, cols);
            let _ = fixed_from_blob::<9>(ValueRef::Blob(&bytes), "F");
        }
    }
}

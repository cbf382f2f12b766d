/*
 * granrom_wire.h -- decode granrom array payloads (docs/wire.md) in C or C++.
 *
 * Header-only, C99, no allocation, no dependencies beyond <stdint.h>/<string.h>. Works on
 * any host byte order: every field is assembled from little-endian bytes.
 *
 * Payload = 80-byte header + raw array data (C order, little-endian):
 *
 *   offset size field
 *        0    4 magic "GRNM"
 *        4    2 version (uint16, = 1)
 *        6    1 dtype code (1 float32, 2 float64, 3 uint8, 4 int32, 5 int64)
 *        7    1 ndim (0..4)
 *        8   16 shape[4] (uint32; unused entries 0)
 *       24    8 tick (uint64)
 *       32    8 sim_time (float64, s)
 *       40    8 control_seq (uint64, last applied control message)
 *       48    4 flags (uint32, GRNM_FLAG_*)
 *       52    4 data_bytes (uint32)
 *       56   12 origin[3] (float32, m)
 *       68   12 spacing[3] (float32, m)
 *       80    . data
 *
 * Usage:
 *
 *   grnm_header h;
 *   const uint8_t *data;
 *   int err = grnm_decode(buf, len, &h, &data);
 *   if (err) { fprintf(stderr, "%s\n", grnm_strerror(err)); ... }
 *   float v = grnm_get_f32(data, i);   // element i (C order), if h.dtype == GRNM_F32
 */
#ifndef GRANROM_WIRE_H
#define GRANROM_WIRE_H

#include <stddef.h>
#include <stdint.h>
#include <string.h>

#ifdef __cplusplus
extern "C" {
#endif

#define GRNM_HEADER_SIZE 80u
#define GRNM_VERSION 1u
#define GRNM_MAX_NDIM 4u

enum grnm_dtype { GRNM_F32 = 1, GRNM_F64 = 2, GRNM_U8 = 3, GRNM_I32 = 4, GRNM_I64 = 5 };

#define GRNM_FLAG_EXTRAPOLATING (1u << 0)
#define GRNM_FLAG_PAUSED (1u << 1)
#define GRNM_FLAG_SENSOR_SURFACE (1u << 2)
#define GRNM_FLAG_WATCHDOG (1u << 3)
#define GRNM_FLAG_LOCKSTEP (1u << 4)

enum grnm_error {
    GRNM_OK = 0,
    GRNM_ERR_SHORT = 1,      /* fewer bytes than the header */
    GRNM_ERR_MAGIC = 2,      /* not "GRNM" */
    GRNM_ERR_VERSION = 3,    /* another wire version */
    GRNM_ERR_DTYPE = 4,      /* unknown dtype code */
    GRNM_ERR_NDIM = 5,       /* ndim > 4 or unused shape entries non-zero */
    GRNM_ERR_SIZE = 6,       /* data_bytes does not match shape x itemsize */
    GRNM_ERR_LENGTH = 7,     /* payload length does not match header + data_bytes */
    GRNM_ERR_NONFINITE = 8   /* NaN or infinity in a header float or in float data */
};

typedef struct grnm_header {
    uint16_t version;
    uint8_t dtype;
    uint8_t ndim;
    uint32_t shape[GRNM_MAX_NDIM];
    uint64_t tick;
    double sim_time;
    uint64_t control_seq;
    uint32_t flags;
    uint32_t data_bytes;
    float origin[3];
    float spacing[3];
} grnm_header;

static inline uint64_t grnm__le(const uint8_t *p, unsigned n) {
    uint64_t v = 0;
    unsigned i;
    for (i = 0; i < n; ++i) v |= (uint64_t)p[i] << (8u * i);
    return v;
}

static inline float grnm__f32(const uint8_t *p) {
    uint32_t u = (uint32_t)grnm__le(p, 4);
    float f;
    memcpy(&f, &u, 4);
    return f;
}

static inline double grnm__f64(const uint8_t *p) {
    uint64_t u = grnm__le(p, 8);
    double d;
    memcpy(&d, &u, 8);
    return d;
}

/* Bytes per element of a dtype code (0 if unknown). */
static inline size_t grnm_itemsize(uint8_t dtype) {
    switch (dtype) {
        case GRNM_F32: case GRNM_I32: return 4;
        case GRNM_F64: case GRNM_I64: return 8;
        case GRNM_U8: return 1;
        default: return 0;
    }
}

/* Number of elements (product of the shape; 1 for ndim 0). */
static inline uint64_t grnm_count(const grnm_header *h) {
    uint64_t n = 1;
    unsigned i;
    for (i = 0; i < h->ndim; ++i) n *= h->shape[i];
    return n;
}

static inline const char *grnm_strerror(int err) {
    switch (err) {
        case GRNM_OK: return "ok";
        case GRNM_ERR_SHORT: return "payload shorter than the 80-byte header";
        case GRNM_ERR_MAGIC: return "bad magic (expected GRNM)";
        case GRNM_ERR_VERSION: return "unsupported wire version";
        case GRNM_ERR_DTYPE: return "unknown dtype code";
        case GRNM_ERR_NDIM: return "bad ndim or shape";
        case GRNM_ERR_SIZE: return "data_bytes does not match the shape";
        case GRNM_ERR_LENGTH: return "payload length does not match the header";
        case GRNM_ERR_NONFINITE: return "non-finite value (NaN or infinity) in the header or the data";
        default: return "unknown error";
    }
}

/* Finite test on raw little-endian bytes (no <math.h>): the exponent bits are not all ones. */
static inline int grnm__finite32(const uint8_t *p) {
    return (grnm__le(p, 4) & 0x7f800000u) != 0x7f800000u;
}
static inline int grnm__finite64(const uint8_t *p) {
    return (grnm__le(p, 8) & 0x7ff0000000000000ull) != 0x7ff0000000000000ull;
}

/* Parse and validate `buf` (`len` bytes): header fields, element count (checked against
 * overflow: data_bytes is 32-bit, so count x itemsize must stay below 2^32), payload length,
 * finite header floats and, for float dtypes, finite data (docs/wire.md's receiver rules).
 * On success *data points at the array. */
static inline int grnm_decode(const uint8_t *buf, size_t len, grnm_header *h, const uint8_t **data) {
    unsigned i;
    uint64_t expect;
    if (len < GRNM_HEADER_SIZE) return GRNM_ERR_SHORT;
    if (memcmp(buf, "GRNM", 4) != 0) return GRNM_ERR_MAGIC;
    h->version = (uint16_t)grnm__le(buf + 4, 2);
    if (h->version != GRNM_VERSION) return GRNM_ERR_VERSION;
    h->dtype = buf[6];
    h->ndim = buf[7];
    if (grnm_itemsize(h->dtype) == 0) return GRNM_ERR_DTYPE;
    if (h->ndim > GRNM_MAX_NDIM) return GRNM_ERR_NDIM;
    for (i = 0; i < GRNM_MAX_NDIM; ++i) {
        h->shape[i] = (uint32_t)grnm__le(buf + 8 + 4 * i, 4);
        if (i >= h->ndim && h->shape[i] != 0) return GRNM_ERR_NDIM;
    }
    h->tick = grnm__le(buf + 24, 8);
    h->sim_time = grnm__f64(buf + 32);
    h->control_seq = grnm__le(buf + 40, 8);
    h->flags = (uint32_t)grnm__le(buf + 48, 4);
    h->data_bytes = (uint32_t)grnm__le(buf + 52, 4);
    for (i = 0; i < 3; ++i) {
        h->origin[i] = grnm__f32(buf + 56 + 4 * i);
        h->spacing[i] = grnm__f32(buf + 68 + 4 * i);
    }
    if (!grnm__finite64(buf + 32)) return GRNM_ERR_NONFINITE;
    for (i = 0; i < 6; ++i)
        if (!grnm__finite32(buf + 56 + 4 * i)) return GRNM_ERR_NONFINITE;
    expect = grnm_itemsize(h->dtype);
    for (i = 0; i < h->ndim; ++i) {
        /* a shape whose byte count would pass 2^32 - 1 (or wrap to 0) is refused */
        if (h->shape[i] != 0 && expect > 0xffffffffull / h->shape[i]) return GRNM_ERR_SIZE;
        expect *= h->shape[i];
    }
    if (expect != h->data_bytes) return GRNM_ERR_SIZE;
    if ((uint64_t)(len - GRNM_HEADER_SIZE) != expect) return GRNM_ERR_LENGTH;
    if (h->dtype == GRNM_F32 || h->dtype == GRNM_F64) {
        size_t k, step = grnm_itemsize(h->dtype);
        const uint8_t *d = buf + GRNM_HEADER_SIZE;
        for (k = 0; k < (size_t)expect; k += step)
            if (step == 4 ? !grnm__finite32(d + k) : !grnm__finite64(d + k)) return GRNM_ERR_NONFINITE;
    }
    if (data) *data = buf + GRNM_HEADER_SIZE;
    return GRNM_OK;
}

/* Element i of the data (C order), converted from little-endian. */
static inline float grnm_get_f32(const uint8_t *data, uint64_t i) { return grnm__f32(data + 4 * i); }
static inline double grnm_get_f64(const uint8_t *data, uint64_t i) { return grnm__f64(data + 8 * i); }
static inline uint8_t grnm_get_u8(const uint8_t *data, uint64_t i) { return data[i]; }
static inline int32_t grnm_get_i32(const uint8_t *data, uint64_t i) { return (int32_t)(uint32_t)grnm__le(data + 4 * i, 4); }
static inline int64_t grnm_get_i64(const uint8_t *data, uint64_t i) { return (int64_t)grnm__le(data + 8 * i, 8); }

/* Element i as double, whatever the dtype. */
static inline double grnm_get(const grnm_header *h, const uint8_t *data, uint64_t i) {
    switch (h->dtype) {
        case GRNM_F32: return grnm_get_f32(data, i);
        case GRNM_F64: return grnm_get_f64(data, i);
        case GRNM_U8: return grnm_get_u8(data, i);
        case GRNM_I32: return grnm_get_i32(data, i);
        case GRNM_I64: return (double)grnm_get_i64(data, i);
        default: return 0.0;
    }
}

#ifdef __cplusplus
}
#endif

#endif /* GRANROM_WIRE_H */

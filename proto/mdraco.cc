/*
 * mdraco.cc - the extern "C" shim around Google Draco 1.5.5 (see mdraco.h).
 *
 * This is the only file of meshik that includes Draco headers or is C++.
 * Every entry point wraps its body in try/catch: no exception and no C++
 * type crosses into C. Results are copied into malloc'd C arrays.
 *
 * Decoding untrusted buffers. Draco validates its input only in part: it
 * trusts several declared counts and allocates for them (a sequential point
 * cloud declaring 2^31 points makes it reserve 24 GiB for positions; a
 * metadata block declaring 2^32 attribute entries loops and allocates 2^32
 * times; nested sub-metadata recurses without a depth limit). So, before
 * Draco sees the buffer, mdraco_decode parses the fixed part of the
 * bitstream itself: header, version (2.2 / 2.3 only), metadata (every
 * varint must be present, nesting at most MDRACO_MAX_METADATA_DEPTH), and the
 * declared point / face counts of the four encoding methods. Those counts
 * must be under the caller's limits and under MDRACO_MAX_ITEMS_PER_BYTE per
 * input byte (Draco's entropy coders squeeze a regular grid into very few
 * bytes, but real geometry stays far below that cap: see the macro).
 * Then, while Draco runs, every operator new on the calling thread is charged
 * to a thread-local memory budget derived from those counts; an allocation
 * over budget throws std::bad_alloc inside Draco, which unwinds (Draco holds
 * its memory in RAII containers) to our catch and becomes MDRACO_E_LIMIT.
 * The replacement operator new/delete below are plain malloc/free when no
 * budget is active, i.e. everywhere outside mdraco_decode.
 *
 * Positions are decoded with Draco's attribute transform skipped and
 * dequantized here with Draco's own arithmetic, so that the quantization
 * bits and range can be reported; non-numeric position types are refused
 * (Draco's ConvertValue would read arbitrary bytes as bool: UB).
 *
 * Encoding uses Draco's SEQUENTIAL methods, which keep point order (the
 * edgebreaker reorders points, drops unreferenced ones and splits
 * non-manifold ones), with a GENERIC int32 "point_id" attribute when the
 * caller gives ids. Draco's encoder has traps of its own, each found by the
 * fuzzer's re-encode round trip or by measurement and avoided below: tiny
 * ranges overflow its float quantizer (we store such positions unquantized),
 * its entropy coder allocates tables as large as the largest value (off
 * above 20 bits or for ids over 2^20), its difference prediction wraps large
 * int32 ranges wrongly (off for large ids), and its explicit-quantization
 * options keep only 6 decimals (not used).
 */
#include "mdraco.h"
#include "mdraco_internal.h"

#include <malloc.h>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <memory>
#include <new>
#include <string>

#include "draco/attributes/attribute_quantization_transform.h"
#include "draco/attributes/point_attribute.h"
#include "draco/compression/config/compression_shared.h"
#include "draco/compression/decode.h"
#include "draco/compression/expert_encode.h"
#include "draco/core/decoder_buffer.h"
#include "draco/core/quantization_utils.h"
#include "draco/core/encoder_buffer.h"
#include "draco/mesh/mesh.h"
#include "draco/metadata/geometry_metadata.h"
#include "draco/point_cloud/point_cloud.h"

/* ------------------------------------------------------------------------- */
/* Allocation budget (thread-local; active only inside mdraco_decode).       */

namespace {
struct alloc_budget {
	bool active;
	bool tripped;   /* an allocation was refused */
	size_t used;
	size_t limit;
};
thread_local alloc_budget tl_budget; /* zero-initialised, no dynamic init */

void *budget_alloc(std::size_t n, bool nothrow)
{
	alloc_budget &b = tl_budget;
	if (b.active && (n > b.limit || b.used > b.limit - n)) {
		b.tripped = true;
		if (nothrow)
			return nullptr;
		throw std::bad_alloc();
	}
	void *p = std::malloc(n ? n : 1);
	if (!p) {
		if (nothrow)
			return nullptr;
		throw std::bad_alloc();
	}
	if (b.active)
		b.used += malloc_usable_size(p);
	return p;
}

void budget_free(void *p) noexcept
{
	if (!p)
		return;
	alloc_budget &b = tl_budget;
	if (b.active) {
		size_t s = malloc_usable_size(p);
		b.used = b.used > s ? b.used - s : 0;
	}
	std::free(p);
}

/* Scoped activation: restores the previous state (calls do not nest, but be safe). */
struct budget_scope {
	alloc_budget saved;
	explicit budget_scope(size_t limit) : saved(tl_budget)
	{
		tl_budget.active = true;
		tl_budget.tripped = false;
		tl_budget.used = 0;
		tl_budget.limit = limit;
	}
	bool tripped() const { return tl_budget.tripped; }
	~budget_scope() { tl_budget = saved; }
};
} /* namespace */

void *operator new(std::size_t n) { return budget_alloc(n, false); }
void *operator new[](std::size_t n) { return budget_alloc(n, false); }
void *operator new(std::size_t n, const std::nothrow_t &) noexcept { return budget_alloc(n, true); }
void *operator new[](std::size_t n, const std::nothrow_t &) noexcept { return budget_alloc(n, true); }
void operator delete(void *p) noexcept { budget_free(p); }
void operator delete[](void *p) noexcept { budget_free(p); }
void operator delete(void *p, std::size_t) noexcept { budget_free(p); }
void operator delete[](void *p, std::size_t) noexcept { budget_free(p); }
void operator delete(void *p, const std::nothrow_t &) noexcept { budget_free(p); }
void operator delete[](void *p, const std::nothrow_t &) noexcept { budget_free(p); }

/* ------------------------------------------------------------------------- */
/* Small helpers.                                                            */

/* Why these numbers: defaults sized for meshes far above the paper's
 * (elephant: 42k vertices) while keeping a hostile buffer's cost bounded. */
#define MDRACO_DEFAULT_MAX_BYTES ((size_t)256 << 20)
#define MDRACO_DEFAULT_MAX_POINTS (16u << 20)
#define MDRACO_DEFAULT_MAX_FACES (32u << 20)
#define MDRACO_MAX_METADATA_DEPTH 16
/* Below this range the encoders do not quantize (see quant_range; mdraco.h). */
#define MDRACO_MIN_RANGE 0x1p-60f
/* Largest |coordinate| the encoders quantize (see check_encode_args). */
#define MDRACO_MAX_COORD 0x1p125f
/* Declared points + faces per input byte. Regular synthetic meshes compress
 * far better than scanned ones: a flat 400 x 400 grid with integer
 * coordinates (every prediction exact) through draco_encoder -cl 10 is ~46
 * items/byte at 14 bits and ~530 at 1 bit (tests/unit/test_draco.c measures
 * both); the horse and the elephant stay under 2. The ratio of such perfect
 * grids grows with their size, so a huge one can hit this cap: that is the
 * price of bounding what a hostile header can claim. */
#define MDRACO_MAX_ITEMS_PER_BYTE 1024u
/* Working memory: a base plus this much per declared point / face. Measured
 * peak of Draco's live allocations: 23 (sequential) to 53 (edgebreaker)
 * bytes per item; 256 is a 5x margin. With the cap above, a hostile len-byte
 * buffer can make Draco hold at most 16 MiB + 256 x 1024 x len + 64 x len. */
#define MDRACO_BUDGET_BASE ((size_t)16 << 20)
#define MDRACO_BUDGET_PER_ITEM ((size_t)256)

static void clear_err(char *err, size_t errlen)
{
	if (err && errlen)
		err[0] = '\0';
}

/* ------------------------------------------------------------------------- */
/* Pre-parse of the fixed part of the bitstream (our own, strict reader).    */

namespace {
struct reader {
	const uint8_t *p;
	size_t len, pos;
	bool u8(uint8_t *v)
	{
		if (pos >= len)
			return false;
		*v = p[pos++];
		return true;
	}
	bool u16(uint16_t *v)
	{
		if (len - pos < 2)
			return false;
		*v = (uint16_t)(p[pos] | (p[pos + 1] << 8));
		pos += 2;
		return true;
	}
	bool i32(int32_t *v)
	{
		if (len - pos < 4)
			return false;
		uint32_t u = (uint32_t)p[pos] | ((uint32_t)p[pos + 1] << 8) |
			     ((uint32_t)p[pos + 2] << 16) | ((uint32_t)p[pos + 3] << 24);
		memcpy(v, &u, 4);
		pos += 4;
		return true;
	}
	/* Draco's unsigned LEB128; up to 5 bytes. Values over 2^32 - 1 come back
	 * as UINT64 > UINT32_MAX so callers reject them (Draco would wrap). */
	bool varint(uint64_t *v)
	{
		uint64_t r = 0;
		for (int i = 0; i < 5; i++) {
			uint8_t b;
			if (!u8(&b))
				return false;
			r |= (uint64_t)(b & 0x7f) << (7 * i);
			if (!(b & 0x80)) {
				*v = r;
				return true;
			}
		}
		return false;
	}
	bool skip(size_t n)
	{
		if (len - pos < n)
			return false;
		pos += n;
		return true;
	}
};

struct header_info {
	int is_mesh;
	int method;
	uint64_t points;  /* declared (edgebreaker: encoded vertices + split symbols) */
	uint64_t faces;   /* declared, 0 for point clouds */
};

/* Draco's Metadata: varint n entries {u8 name_len, name, varint size (> 0), bytes},
 * varint n sub-metadata {u8 name_len, name, Metadata}. */
bool skip_metadata(reader &r, int depth)
{
	if (depth > MDRACO_MAX_METADATA_DEPTH)
		return false;
	uint64_t n;
	if (!r.varint(&n) || n > r.len)
		return false;
	for (uint64_t i = 0; i < n; i++) {
		uint8_t nl;
		uint64_t sz;
		if (!r.u8(&nl) || !r.skip(nl) || !r.varint(&sz) || sz == 0 || !r.skip(sz))
			return false;
	}
	if (!r.varint(&n) || n > r.len)
		return false;
	for (uint64_t i = 0; i < n; i++) {
		uint8_t nl;
		if (!r.u8(&nl) || !r.skip(nl) || !skip_metadata(r, depth + 1))
			return false;
	}
	return true;
}

/* Returns MDRACO_OK and fills *h, or an error with a message. */
int parse_header(const uint8_t *buf, size_t len, header_info *h, char *err, size_t errlen)
{
	reader r = {buf, len, 0};
	uint8_t vmaj, vmin, type, method;
	uint16_t flags;
	if (len < 5 || memcmp(buf, "DRACO", 5) != 0)
		return mdraco_fail(err, errlen, MDRACO_E_INVALID, "not a Draco buffer (no DRACO magic)");
	r.pos = 5;
	if (!r.u8(&vmaj) || !r.u8(&vmin) || !r.u8(&type) || !r.u8(&method) || !r.u16(&flags))
		return mdraco_fail(err, errlen, MDRACO_E_INVALID, "Draco buffer truncated in its header");
	if (type != draco::POINT_CLOUD && type != draco::TRIANGULAR_MESH)
		return mdraco_fail(err, errlen, MDRACO_E_INVALID, "Draco geometry type %u is not a mesh or point cloud", type);
	h->is_mesh = type == draco::TRIANGULAR_MESH;
	h->method = method;
	if (vmaj != 2 || vmin < 2 || vmin > (h->is_mesh ? 2 : 3))
		return mdraco_fail(err, errlen, MDRACO_E_INVALID,
			    "unsupported Draco bitstream version %u.%u (meshik accepts 2.2, written by Draco >= 1.3)",
			    vmaj, vmin);
	if (flags & 0x8000) { /* METADATA_FLAG_MASK */
		uint64_t n;
		if (!r.varint(&n) || n > len)
			return mdraco_fail(err, errlen, MDRACO_E_INVALID, "Draco metadata truncated or corrupt");
		for (uint64_t i = 0; i < n; i++) {
			uint64_t uid;
			if (!r.varint(&uid) || !skip_metadata(r, 0))
				return mdraco_fail(err, errlen, MDRACO_E_INVALID, "Draco metadata truncated or corrupt");
		}
		if (!skip_metadata(r, 0))
			return mdraco_fail(err, errlen, MDRACO_E_INVALID, "Draco metadata truncated or corrupt");
	}
	h->points = h->faces = 0;
	if (!h->is_mesh) {
		int32_t np;
		if (method != draco::POINT_CLOUD_SEQUENTIAL_ENCODING && method != draco::POINT_CLOUD_KD_TREE_ENCODING)
			return mdraco_fail(err, errlen, MDRACO_E_INVALID, "unknown Draco point cloud method %u", method);
		if (!r.i32(&np) || np < 0)
			return mdraco_fail(err, errlen, MDRACO_E_INVALID, "Draco point count truncated or negative");
		h->points = (uint64_t)np;
	} else if (method == draco::MESH_SEQUENTIAL_ENCODING) {
		if (!r.varint(&h->faces) || !r.varint(&h->points))
			return mdraco_fail(err, errlen, MDRACO_E_INVALID, "Draco mesh counts truncated");
		/* Every face index takes at least one bit, so... well: Draco itself
		 * demands 3 bytes per face here (faces <= remaining / 3). */
		if (h->faces > (len - r.pos) / 3)
			return mdraco_fail(err, errlen, MDRACO_E_INVALID,
				    "Draco mesh declares %llu faces, more than its %zu remaining bytes can hold",
				    (unsigned long long)h->faces, len - r.pos);
	} else if (method == draco::MESH_EDGEBREAKER_ENCODING) {
		uint8_t trav, nattr;
		uint64_t verts, faces, syms, splits;
		if (!r.u8(&trav) || !r.varint(&verts) || !r.varint(&faces) || !r.u8(&nattr) ||
		    !r.varint(&syms) || !r.varint(&splits))
			return mdraco_fail(err, errlen, MDRACO_E_INVALID, "Draco edgebreaker header truncated");
		if (trav > 2)
			return mdraco_fail(err, errlen, MDRACO_E_INVALID, "unknown Draco edgebreaker traversal %u", trav);
		if (syms > faces || splits > syms)
			return mdraco_fail(err, errlen, MDRACO_E_INVALID, "Draco edgebreaker counts inconsistent");
		h->points = verts + splits;
		h->faces = faces;
	} else {
		return mdraco_fail(err, errlen, MDRACO_E_INVALID, "unknown Draco mesh method %u", method);
	}
	return MDRACO_OK;
}

/* Reads one integer attribute value (1 component) as int64; false if not representable. */
bool read_int_value(const draco::PointAttribute *a, draco::AttributeValueIndex avi, int64_t *out)
{
	uint8_t raw[8];
	const int64_t pos = a->GetBytePos(avi);
	const size_t sz = draco::DataTypeLength(a->data_type());
	if (sz == 0 || sz > 8 || pos < 0 || (uint64_t)pos + sz > a->buffer()->data_size())
		return false;
	memcpy(raw, a->buffer()->data() + pos, sz);
	switch (a->data_type()) {
	case draco::DT_INT8: { int8_t v; memcpy(&v, raw, 1); *out = v; return true; }
	case draco::DT_UINT8: { uint8_t v; memcpy(&v, raw, 1); *out = v; return true; }
	case draco::DT_INT16: { int16_t v; memcpy(&v, raw, 2); *out = v; return true; }
	case draco::DT_UINT16: { uint16_t v; memcpy(&v, raw, 2); *out = v; return true; }
	case draco::DT_INT32: { int32_t v; memcpy(&v, raw, 4); *out = v; return true; }
	case draco::DT_UINT32: { uint32_t v; memcpy(&v, raw, 4); *out = v; return true; }
	case draco::DT_INT64: { int64_t v; memcpy(&v, raw, 8); *out = v; return true; }
	case draco::DT_UINT64: {
		uint64_t v;
		memcpy(&v, raw, 8);
		if (v > (uint64_t)INT64_MAX)
			return false;
		*out = (int64_t)v;
		return true;
	}
	default:
		return false;
	}
}

/* One position: dequantized exactly as Draco's AttributeQuantizationTransform
 * does (float(q) * (range / max_q) + min, in float), or converted when the
 * attribute was not quantized. */
bool read_position(const draco::PointAttribute *a, const draco::AttributeQuantizationTransform *q,
		   const draco::Dequantizer &deq, draco::AttributeValueIndex avi, float v[3])
{
	if (!q)
		return a->ConvertValue<float, 3>(avi, v);
	const int64_t pos = a->GetBytePos(avi);
	int32_t raw[3];
	if (pos < 0 || (uint64_t)pos + sizeof raw > a->buffer()->data_size())
		return false;
	memcpy(raw, a->buffer()->data() + pos, sizeof raw);
	for (int c = 0; c < 3; c++)
		v[c] = deq.DequantizeFloat(raw[c]) + q->min_value(c);
	return true;
}

bool is_int_type(draco::DataType t)
{
	return t >= draco::DT_INT8 && t <= draco::DT_UINT64;
}

/* The point-id attribute (see mdraco.h), or nullptr. */
const draco::PointAttribute *find_point_ids(const draco::PointCloud &pc)
{
	const draco::PointAttribute *first = nullptr;
	for (int32_t i = 0; i < pc.num_attributes(); i++) {
		const draco::PointAttribute *a = pc.attribute(i);
		if (!a || a->attribute_type() != draco::GeometryAttribute::GENERIC ||
		    a->num_components() != 1 || !is_int_type(a->data_type()))
			continue;
		const draco::AttributeMetadata *md = pc.GetAttributeMetadataByAttributeId(i);
		std::string name;
		if (md && md->GetEntryString("name", &name) && name == MDRACO_POINT_ID_NAME)
			return a;
		if (!first)
			first = a;
	}
	return first;
}

/* Does the attribute have a value for every point? */
bool covers_points(const draco::PointAttribute *a, uint32_t n)
{
	if (a->is_mapping_identity())
		return a->size() >= n;
	return a->indices_map_size() >= n;
}

int decode_impl(const uint8_t *buf, size_t len, const mdraco_limits *lim,
		mdraco_geometry *out, char *err, size_t errlen)
{
	size_t max_bytes = lim && lim->max_bytes ? lim->max_bytes : MDRACO_DEFAULT_MAX_BYTES;
	uint64_t max_points = lim && lim->max_points ? lim->max_points : MDRACO_DEFAULT_MAX_POINTS;
	uint64_t max_faces = lim && lim->max_faces ? lim->max_faces : MDRACO_DEFAULT_MAX_FACES;
	int expect = lim ? lim->expect : MDRACO_EXPECT_ANY;

	if (len == 0)
		return mdraco_fail(err, errlen, MDRACO_E_INVALID, "empty Draco buffer");
	if (len > max_bytes)
		return mdraco_fail(err, errlen, MDRACO_E_TOO_LARGE, "Draco buffer of %zu bytes is over the limit of %zu bytes",
			    len, max_bytes);
	header_info h = {0, 0, 0, 0};
	int rc = parse_header(buf, len, &h, err, errlen);
	if (rc)
		return rc;
	if (expect == MDRACO_EXPECT_MESH && !h.is_mesh)
		return mdraco_fail(err, errlen, MDRACO_E_KIND, "a Draco point cloud was given where a mesh (with faces) is needed");
	if (expect == MDRACO_EXPECT_POINT_CLOUD && h.is_mesh)
		return mdraco_fail(err, errlen, MDRACO_E_KIND, "a Draco mesh was given where a point cloud is needed");
	if (h.points > max_points)
		return mdraco_fail(err, errlen, MDRACO_E_LIMIT, "Draco buffer declares %llu points, over the limit of %llu",
			    (unsigned long long)h.points, (unsigned long long)max_points);
	if (h.faces > max_faces)
		return mdraco_fail(err, errlen, MDRACO_E_LIMIT, "Draco buffer declares %llu faces, over the limit of %llu",
			    (unsigned long long)h.faces, (unsigned long long)max_faces);
	if (h.points + h.faces > (uint64_t)MDRACO_MAX_ITEMS_PER_BYTE * len)
		return mdraco_fail(err, errlen, MDRACO_E_INVALID,
			    "Draco buffer declares %llu points and %llu faces, implausibly many for its %zu bytes (limit: %u per byte)",
			    (unsigned long long)h.points, (unsigned long long)h.faces, len, MDRACO_MAX_ITEMS_PER_BYTE);
	if (h.points == 0 && !h.is_mesh)
		return mdraco_fail(err, errlen, MDRACO_E_INVALID, "Draco point cloud has no points");

	size_t budget = lim && lim->max_memory ? lim->max_memory
		: MDRACO_BUDGET_BASE + MDRACO_BUDGET_PER_ITEM * (size_t)(h.points + h.faces) + 64 * len;

	std::unique_ptr<draco::PointCloud> pc;
	budget_scope scope(budget);
	try {
		draco::DecoderBuffer db;
		db.Init(reinterpret_cast<const char *>(buf), len);
		draco::Decoder dec;
		/* Keep positions quantized: we dequantize them ourselves (same
		 * arithmetic as Draco's) and so learn the bits and the range. */
		dec.SetSkipAttributeTransform(draco::GeometryAttribute::POSITION);
		if (h.is_mesh) {
			auto so = dec.DecodeMeshFromBuffer(&db);
			if (!so.ok())
				return mdraco_fail(err, errlen, MDRACO_E_INVALID, "Draco buffer truncated or corrupt: %s",
					    so.status().error_msg());
			pc = std::move(so).value();
		} else {
			auto so = dec.DecodePointCloudFromBuffer(&db);
			if (!so.ok())
				return mdraco_fail(err, errlen, MDRACO_E_INVALID, "Draco buffer truncated or corrupt: %s",
					    so.status().error_msg());
			pc = std::move(so).value();
		}
	} catch (const std::bad_alloc &) {
		if (scope.tripped())
			return mdraco_fail(err, errlen, MDRACO_E_LIMIT,
				    "decoding this Draco buffer needs more than its memory budget of %zu bytes", budget);
		return mdraco_fail(err, errlen, MDRACO_E_NOMEM, "out of memory decoding a Draco buffer");
	} catch (const std::length_error &) {
		return mdraco_fail(err, errlen, MDRACO_E_INVALID, "Draco buffer declares an impossible size");
	}
	if (!pc)
		return mdraco_fail(err, errlen, MDRACO_E_INVALID, "Draco buffer did not decode to a geometry");

	const draco::Mesh *mesh = h.is_mesh ? static_cast<const draco::Mesh *>(pc.get()) : nullptr;
	const uint64_t np = pc->num_points();
	const uint64_t nf = mesh ? mesh->num_faces() : 0;
	if (np == 0)
		return mdraco_fail(err, errlen, MDRACO_E_INVALID, "Draco geometry has no points");
	if (np > max_points)
		return mdraco_fail(err, errlen, MDRACO_E_LIMIT, "Draco geometry has %llu points, over the limit of %llu",
			    (unsigned long long)np, (unsigned long long)max_points);
	if (nf > max_faces)
		return mdraco_fail(err, errlen, MDRACO_E_LIMIT, "Draco geometry has %llu faces, over the limit of %llu",
			    (unsigned long long)nf, (unsigned long long)max_faces);
	if (mesh && nf == 0)
		return mdraco_fail(err, errlen, MDRACO_E_INVALID, "Draco mesh has no faces");
	const draco::PointAttribute *pos = pc->GetNamedAttribute(draco::GeometryAttribute::POSITION);
	if (!pos)
		return mdraco_fail(err, errlen, MDRACO_E_INVALID, "Draco geometry has no POSITION attribute");
	if (pos->num_components() != 3)
		return mdraco_fail(err, errlen, MDRACO_E_INVALID, "Draco positions have %d components, not 3",
			    (int)pos->num_components());
	if (!covers_points(pos, (uint32_t)np))
		return mdraco_fail(err, errlen, MDRACO_E_INVALID, "Draco positions do not cover every point");
	const draco::PointAttribute *ids = find_point_ids(*pc);
	if (ids && !covers_points(ids, (uint32_t)np))
		return mdraco_fail(err, errlen, MDRACO_E_INVALID, "Draco point ids do not cover every point");

	std::unique_ptr<draco::AttributeQuantizationTransform> quant;
	draco::Dequantizer deq;
	{
		const draco::AttributeTransformData *td = pos->GetAttributeTransformData();
		if (td && td->transform_type() == draco::ATTRIBUTE_QUANTIZATION_TRANSFORM) {
			quant.reset(new draco::AttributeQuantizationTransform());
			if (!quant->InitFromAttribute(*pos) || quant->quantization_bits() < 1 ||
			    quant->quantization_bits() > 30 || quant->min_values().size() != 3 ||
			    (pos->data_type() != draco::DT_UINT32 && pos->data_type() != draco::DT_INT32) ||
			    !deq.Init(quant->range(), (int32_t)((1u << quant->quantization_bits()) - 1)))
				return mdraco_fail(err, errlen, MDRACO_E_INVALID, "Draco position quantization parameters are invalid");
		} else if (pos->GetAttributeTransformData()) {
			return mdraco_fail(err, errlen, MDRACO_E_INVALID, "Draco positions use an unsupported transform");
		} else if (pos->data_type() != draco::DT_FLOAT32 && pos->data_type() != draco::DT_FLOAT64 &&
			   !(pos->data_type() >= draco::DT_INT8 && pos->data_type() <= draco::DT_UINT32)) {
			/* e.g. DT_BOOL: Draco's ConvertValue would load arbitrary bytes as bool (UB) */
			return mdraco_fail(err, errlen, MDRACO_E_INVALID, "Draco positions have an unsupported data type (%d)",
				    (int)pos->data_type());
		}
	}

	/* Copy out (the budget stays active: these are malloc, not new). */
	float *P = (float *)malloc((size_t)np * 3 * sizeof(float));
	uint32_t *T = nf ? (uint32_t *)malloc((size_t)nf * 3 * sizeof(uint32_t)) : nullptr;
	int32_t *I = ids ? (int32_t *)malloc((size_t)np * sizeof(int32_t)) : nullptr;
	if (!P || (nf && !T) || (ids && !I)) {
		free(P);
		free(T);
		free(I);
		return mdraco_fail(err, errlen, MDRACO_E_NOMEM, "out of memory copying a decoded Draco geometry");
	}
	for (uint32_t i = 0; i < np; i++) {
		const draco::AttributeValueIndex avi = pos->mapped_index(draco::PointIndex(i));
		float v[3];
		if (avi.value() >= pos->size() || !read_position(pos, quant.get(), deq, avi, v)) {
			rc = mdraco_fail(err, errlen, MDRACO_E_INVALID, "Draco position of point %u cannot be read", i);
			goto bad;
		}
		if (!std::isfinite(v[0]) || !std::isfinite(v[1]) || !std::isfinite(v[2])) {
			rc = mdraco_fail(err, errlen, MDRACO_E_INVALID, "Draco position of point %u is not finite", i);
			goto bad;
		}
		memcpy(P + 3 * (size_t)i, v, sizeof v);
		if (ids) {
			const draco::AttributeValueIndex ivi = ids->mapped_index(draco::PointIndex(i));
			int64_t id;
			if (ivi.value() >= ids->size() || !read_int_value(ids, ivi, &id) || id < 0 || id > INT32_MAX) {
				rc = mdraco_fail(err, errlen, MDRACO_E_INVALID,
					  "Draco point id of point %u is unreadable, negative or over 2^31 - 1", i);
				goto bad;
			}
			I[i] = (int32_t)id;
		}
	}
	for (uint32_t f = 0; f < nf; f++) {
		const draco::Mesh::Face &face = mesh->face(draco::FaceIndex(f));
		for (int k = 0; k < 3; k++) {
			uint32_t v = face[k].value();
			if (v >= np) {
				rc = mdraco_fail(err, errlen, MDRACO_E_INVALID, "Draco face %u has index %u out of range (%llu points)",
					  f, v, (unsigned long long)np);
				goto bad;
			}
			T[3 * (size_t)f + k] = v;
		}
	}
	out->is_mesh = h.is_mesh;
	out->num_points = (uint32_t)np;
	out->num_faces = (uint32_t)nf;
	out->positions = P;
	out->triangles = T;
	out->point_ids = I;
	out->position_bits = quant ? quant->quantization_bits() : 0;
	out->position_range = quant ? quant->range() : 0.0f;
	return MDRACO_OK;
bad:
	free(P);
	free(T);
	free(I);
	return rc;
}

/* The quantization range, computed in float exactly as Draco's
 * AttributeQuantizationTransform::ComputeParameters does (the largest
 * per-axis extent). Returns false when the extent overflows float. Below
 * MDRACO_MIN_RANGE the encoders store positions unquantized: Draco computes
 * (2^bits - 1) / range in float, which overflows for ranges below ~2^-98
 * and garbles the values (found by the fuzzer). (Draco's explicit
 * quantization is no way out: its options store the origin and range via
 * std::to_string, i.e. to 6 decimals.) */
bool quant_range(const float *positions, uint32_t n, float *range)
{
	float lo[3], hi[3];
	for (int c = 0; c < 3; c++)
		lo[c] = hi[c] = positions[c];
	for (size_t i = 1; i < n; i++)
		for (int c = 0; c < 3; c++) {
			const float v = positions[3 * i + c];
			if (v < lo[c])
				lo[c] = v;
			if (v > hi[c])
				hi[c] = v;
		}
	float r = 0.0f;
	for (int c = 0; c < 3; c++)
		if (hi[c] - lo[c] > r)
			r = hi[c] - lo[c];
	*range = r;
	return std::isfinite(r);
}

int check_encode_args(const float *positions, uint32_t num_points, const int32_t *point_ids, int *bits,
		      void **out, size_t *out_len, char *err, size_t errlen)
{
	if (!out || !out_len)
		return mdraco_fail(err, errlen, MDRACO_E_ARG, "mdraco_encode: NULL output");
	*out = nullptr;
	*out_len = 0;
	if (!positions || num_points == 0)
		return mdraco_fail(err, errlen, MDRACO_E_ARG, "mdraco_encode: no points");
	if (num_points > (uint32_t)INT32_MAX)
		return mdraco_fail(err, errlen, MDRACO_E_ARG, "mdraco_encode: too many points");
	if (*bits == 0)
		*bits = MDRACO_DEFAULT_BITS;
	if (*bits < 1 || *bits > 30)
		return mdraco_fail(err, errlen, MDRACO_E_ARG, "quantization bits must be 1..30, not %d", *bits);
	for (size_t i = 0; i < (size_t)num_points * 3; i++)
		if (!std::isfinite(positions[i]))
			return mdraco_fail(err, errlen, MDRACO_E_ARG, "position %zu of point %zu is not finite", i % 3, i / 3);
	if (point_ids)
		for (uint32_t i = 0; i < num_points; i++)
			if (point_ids[i] < 0)
				return mdraco_fail(err, errlen, MDRACO_E_ARG, "point id of point %u is negative", i);
	float range;
	if (!quant_range(positions, num_points, &range))
		return mdraco_fail(err, errlen, MDRACO_E_ARG, "positions span a range too large for float (over 3.4e38)");
	/* Near FLT_MAX Draco's dequantization (q * range / max_q + min) rounds
	 * to infinity (fuzzer): keep quantized coordinates under 2^125. */
	if (range >= MDRACO_MIN_RANGE)
		for (size_t i = 0; i < (size_t)num_points * 3; i++)
			if (std::fabs(positions[i]) > MDRACO_MAX_COORD)
				return mdraco_fail(err, errlen, MDRACO_E_ARG,
					    "coordinate %zu of point %zu is too large to quantize (|x| over 4.2e37)", i % 3,
					    i / 3);
	return MDRACO_OK;
}

/* Adds positions (+ ids) to pc, which has num_points points. Returns the
 * position attribute id; *id_att gets the point-id attribute's (-1 if none). */
int add_attributes(draco::PointCloud &pc, const float *positions, uint32_t n, const int32_t *point_ids, int *id_att)
{
	*id_att = -1;
	pc.set_num_points(n);
	draco::GeometryAttribute ga;
	ga.Init(draco::GeometryAttribute::POSITION, nullptr, 3, draco::DT_FLOAT32, false, 3 * sizeof(float), 0);
	const int pos_id = pc.AddAttribute(ga, true, n);
	draco::PointAttribute *pa = pc.attribute(pos_id);
	for (uint32_t i = 0; i < n; i++)
		pa->SetAttributeValue(draco::AttributeValueIndex(i), positions + 3 * (size_t)i);
	if (point_ids) {
		draco::GeometryAttribute gi;
		gi.Init(draco::GeometryAttribute::GENERIC, nullptr, 1, draco::DT_INT32, false, sizeof(int32_t), 0);
		const int id_id = pc.AddAttribute(gi, true, n);
		draco::PointAttribute *ia = pc.attribute(id_id);
		for (uint32_t i = 0; i < n; i++)
			ia->SetAttributeValue(draco::AttributeValueIndex(i), point_ids + i);
		std::unique_ptr<draco::AttributeMetadata> md(new draco::AttributeMetadata());
		md->AddEntryString("name", MDRACO_POINT_ID_NAME);
		pc.AddAttributeMetadata(id_id, std::move(md));
		*id_att = id_id;
	}
	return pos_id;
}

int finish_encode(draco::ExpertEncoder &enc, void **out, size_t *out_len, char *err, size_t errlen)
{
	draco::EncoderBuffer eb;
	const draco::Status st = enc.EncodeToBuffer(&eb);
	if (!st.ok())
		return mdraco_fail(err, errlen, MDRACO_E_INTERNAL, "Draco encoder failed: %s", st.error_msg());
	void *p = malloc(eb.size() ? eb.size() : 1);
	if (!p)
		return mdraco_fail(err, errlen, MDRACO_E_NOMEM, "out of memory for the Draco buffer");
	memcpy(p, eb.data(), eb.size());
	*out = p;
	*out_len = eb.size();
	return MDRACO_OK;
}
} /* namespace */

/* ------------------------------------------------------------------------- */
/* The C API.                                                                */

extern "C" int mdraco_decode(const void *buf, size_t len, const mdraco_limits *lim, mdraco_geometry *out,
			     char *err, size_t errlen)
{
	clear_err(err, errlen);
	if (!out)
		return mdraco_fail(err, errlen, MDRACO_E_ARG, "mdraco_decode: NULL output");
	memset(out, 0, sizeof *out);
	if (!buf && len)
		return mdraco_fail(err, errlen, MDRACO_E_ARG, "mdraco_decode: NULL buffer");
	try {
		return decode_impl(static_cast<const uint8_t *>(buf), len, lim, out, err, errlen);
	} catch (const std::bad_alloc &) {
		return mdraco_fail(err, errlen, MDRACO_E_NOMEM, "out of memory decoding a Draco buffer");
	} catch (const std::exception &e) {
		return mdraco_fail(err, errlen, MDRACO_E_INTERNAL, "Draco decoder failed: %s", e.what());
	} catch (...) {
		return mdraco_fail(err, errlen, MDRACO_E_INTERNAL, "Draco decoder failed");
	}
}

extern "C" void mdraco_geometry_free(mdraco_geometry *g)
{
	if (!g)
		return;
	free(g->positions);
	free(g->triangles);
	free(g->point_ids);
	memset(g, 0, sizeof *g);
}

/* Encoding speed: 5 is Draco's default balance; sequential encoding is fast
 * at any speed (tests/unit/test_draco.c measures it). But Draco's entropy
 * coder sizes its frequency tables by the largest value it codes (a
 * quantized residual, a point id): at 30 bits it allocated > 1 GiB and took
 * seconds (measured, at any speed), ids near 2^31 made it ask for 4 GiB
 * (fuzzer). Above MDRACO_ENTROPY_MAX_BITS, or with ids over
 * MDRACO_ENTROPY_MAX_ID, we switch Draco's attribute entropy coding off:
 * values are stored as raw 1-4 byte integers (a standard Draco option
 * every decoder reads). Within those limits the tables stay under ~24 MiB. */
#define MDRACO_ENCODE_SPEED 5
#define MDRACO_ENTROPY_MAX_BITS 20
#define MDRACO_ENTROPY_MAX_ID (1 << 20)
static void set_encoder_options(draco::ExpertEncoder &enc, int bits, const int32_t *point_ids, uint32_t n,
				int id_att)
{
	enc.SetSpeedOptions(MDRACO_ENCODE_SPEED, MDRACO_ENCODE_SPEED);
	bool entropy = bits <= MDRACO_ENTROPY_MAX_BITS, big_ids = false;
	for (uint32_t i = 0; point_ids && i < n && !big_ids; i++)
		big_ids = point_ids[i] > MDRACO_ENTROPY_MAX_ID;
	if (!entropy || big_ids)
		enc.SetUseBuiltInAttributeCompression(false);
	/* Draco's difference prediction wraps int32 ranges wrongly: ids
	 * {5, 2^31 - 1} came back as {-5, 2^31 - 1} (measured). Small ids are
	 * safe and predict well (0, 1, 2, ... costs nothing). */
	if (big_ids)
		enc.SetAttributePredictionScheme(id_att, draco::PREDICTION_NONE);
}

static int encode_mesh(const float *positions, uint32_t num_points, const uint32_t *triangles,
		       uint32_t num_faces, const int32_t *point_ids, int bits, int method, void **out,
		       size_t *out_len, char *err, size_t errlen)
{
	clear_err(err, errlen);
	int rc = check_encode_args(positions, num_points, point_ids, &bits, out, out_len, err, errlen);
	if (rc)
		return rc;
	if (!triangles || num_faces == 0)
		return mdraco_fail(err, errlen, MDRACO_E_ARG, "mdraco_encode_mesh: no triangles (use mdraco_encode_point_cloud)");
	if (num_faces > (uint32_t)INT32_MAX / 3)
		return mdraco_fail(err, errlen, MDRACO_E_ARG, "mdraco_encode_mesh: too many triangles");
	for (size_t i = 0; i < (size_t)num_faces * 3; i++)
		if (triangles[i] >= num_points)
			return mdraco_fail(err, errlen, MDRACO_E_ARG, "triangle %zu has index %u out of range (%u points)", i / 3,
				    triangles[i], num_points);
	try {
		draco::Mesh mesh;
		int id_att;
		const int pos_id = add_attributes(mesh, positions, num_points, point_ids, &id_att);
		mesh.SetNumFaces(num_faces);
		for (uint32_t f = 0; f < num_faces; f++) {
			draco::Mesh::Face face;
			for (int k = 0; k < 3; k++)
				face[k] = draco::PointIndex(triangles[3 * (size_t)f + k]);
			mesh.SetFace(draco::FaceIndex(f), face);
		}
		draco::ExpertEncoder enc(mesh);
		float range;
		quant_range(positions, num_points, &range); /* finite: checked in check_encode_args */
		if (range >= MDRACO_MIN_RANGE)
			enc.SetAttributeQuantization(pos_id, bits);
		set_encoder_options(enc, bits, point_ids, num_points, id_att);
		enc.SetEncodingMethod(method);
		/* Not "compress_connectivity": Draco 1.5.5's own decoder then rejects
		 * any sequential mesh smaller than 3 bytes per face (its check
		 * faces <= remaining / 3 assumes raw indices); measured in test_draco. */
		return finish_encode(enc, out, out_len, err, errlen);
	} catch (const std::bad_alloc &) {
		return mdraco_fail(err, errlen, MDRACO_E_NOMEM, "out of memory encoding a Draco mesh");
	} catch (const std::exception &e) {
		return mdraco_fail(err, errlen, MDRACO_E_INTERNAL, "Draco encoder failed: %s", e.what());
	} catch (...) {
		return mdraco_fail(err, errlen, MDRACO_E_INTERNAL, "Draco encoder failed");
	}
}

extern "C" int mdraco_encode_mesh(const float *positions, uint32_t num_points, const uint32_t *triangles,
				  uint32_t num_faces, const int32_t *point_ids, int bits, void **out,
				  size_t *out_len, char *err, size_t errlen)
{
	return encode_mesh(positions, num_points, triangles, num_faces, point_ids, bits,
			   draco::MESH_SEQUENTIAL_ENCODING, out, out_len, err, errlen);
}

extern "C" int mdraco_encode_mesh_edgebreaker(const float *positions, uint32_t num_points,
					      const uint32_t *triangles, uint32_t num_faces,
					      const int32_t *point_ids, int bits, void **out, size_t *out_len,
					      char *err, size_t errlen)
{
	return encode_mesh(positions, num_points, triangles, num_faces, point_ids, bits,
			   draco::MESH_EDGEBREAKER_ENCODING, out, out_len, err, errlen);
}

extern "C" int mdraco_encode_point_cloud(const float *positions, uint32_t num_points, const int32_t *point_ids,
					 int bits, void **out, size_t *out_len, char *err, size_t errlen)
{
	clear_err(err, errlen);
	int rc = check_encode_args(positions, num_points, point_ids, &bits, out, out_len, err, errlen);
	if (rc)
		return rc;
	try {
		draco::PointCloud pc;
		int id_att;
		const int pos_id = add_attributes(pc, positions, num_points, point_ids, &id_att);
		draco::ExpertEncoder enc(pc);
		float range;
		quant_range(positions, num_points, &range); /* finite: checked in check_encode_args */
		if (range >= MDRACO_MIN_RANGE)
			enc.SetAttributeQuantization(pos_id, bits);
		set_encoder_options(enc, bits, point_ids, num_points, id_att);
		enc.SetEncodingMethod(draco::POINT_CLOUD_SEQUENTIAL_ENCODING);
		return finish_encode(enc, out, out_len, err, errlen);
	} catch (const std::bad_alloc &) {
		return mdraco_fail(err, errlen, MDRACO_E_NOMEM, "out of memory encoding a Draco point cloud");
	} catch (const std::exception &e) {
		return mdraco_fail(err, errlen, MDRACO_E_INTERNAL, "Draco encoder failed: %s", e.what());
	} catch (...) {
		return mdraco_fail(err, errlen, MDRACO_E_INTERNAL, "Draco encoder failed");
	}
}

extern "C" void mdraco_free(void *p)
{
	free(p);
}

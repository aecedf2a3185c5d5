/*
 * gltf.c - a binary glTF 2.0 (.glb) of a pose sequence: the reference, one
 * morph target per pose, an animation through them (DESIGN.md, "glTF").
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "util.h"
#include "mmsg.h"

static void put32(unsigned char *p, uint32_t v)
{
	memcpy(p, &v, 4); /* little-endian hosts (store.c checks it at build) */
}

/* The float d nearest to p - b for which b + d, added in float32, is p;
 * when none is (|b| much larger than |p|: b + d moves in b's ulps), the
 * closest found, within one ulp of max(|b|, |p|). */
static float displacement(float b, float p)
{
	float d = (float)((double)p - (double)b);
	for (int k = 0; k < 4; k++) {
		volatile float sum = b + d;
		if (sum == p)
			break;
		d = nextafterf(d, sum < p ? INFINITY : -INFINITY);
	}
	volatile float sum = b + d;
	if (sum != p)
		d = (float)((double)p - (double)b);
	return d;
}

static void vec3_bounds(const float *v, size_t n, float mn[3], float mx[3])
{
	for (int r = 0; r < 3; r++) {
		mn[r] = n ? INFINITY : 0;
		mx[r] = n ? -INFINITY : 0;
	}
	for (size_t i = 0; i < n; i++)
		for (int r = 0; r < 3; r++) {
			mn[r] = fminf(mn[r], v[3 * i + r]);
			mx[r] = fmaxf(mx[r], v[3 * i + r]);
		}
}

static void json_floats(mmsg_buf *b, const float *v, size_t n)
{
	double d[3];
	for (size_t i = 0; i < n; i++)
		d[i] = v[i];
	mmsg_json_doubles(b, d, n, MMSG_PREC_FLOAT);
}

/* One buffer view + accessor (the caller numbers them alike). */
static void view_json(mmsg_buf *b, size_t offset, size_t len, int target, int first)
{
	char num[160];
	int k = target ? snprintf(num, sizeof num, "%s{\"buffer\":0,\"byteOffset\":%zu,\"byteLength\":%zu,\"target\":%d}",
	                          first ? "" : ",", offset, len, target)
	               : snprintf(num, sizeof num, "%s{\"buffer\":0,\"byteOffset\":%zu,\"byteLength\":%zu}",
	                          first ? "" : ",", offset, len);
	mmsg_buf_append(b, num, (size_t)k);
}

static void accessor_json(mmsg_buf *b, int view, int ctype, size_t count, const char *type,
                          const float *mn, const float *mx, int nminmax, int first)
{
	char num[160];
	int k = snprintf(num, sizeof num, "%s{\"bufferView\":%d,\"componentType\":%d,\"count\":%zu,\"type\":\"%s\"",
	                 first ? "" : ",", view, ctype, count, type);
	mmsg_buf_append(b, num, (size_t)k);
	if (nminmax) {
		mmsg_buf_append_lit(b, ",\"min\":");
		json_floats(b, mn, (size_t)nminmax);
		mmsg_buf_append_lit(b, ",\"max\":");
		json_floats(b, mx, (size_t)nminmax);
	}
	mmsg_buf_append_lit(b, "}");
}

size_t mkd_gltf_size(size_t nv, size_t nt, size_t frames)
{
	return 12 * nv + 12 * nt + 12 * nv * frames + 4 * frames + 4 * frames * frames;
}

/* Where each part of the binary chunk starts (bytes). */
typedef struct glb_layout {
	size_t nv, nt, frames;
	size_t targets_at, times_at, weights_at, bin_len;
} glb_layout;

static glb_layout layout_of(size_t nv, size_t nt, size_t frames)
{
	glb_layout L = {nv, nt, frames, 0, 0, 0, mkd_gltf_size(nv, nt, frames)};
	L.targets_at = 12 * nv + 12 * nt;
	L.times_at = L.targets_at + 12 * nv * frames;
	L.weights_at = L.times_at + 4 * frames;
	return L;
}

/* The binary chunk: base, triangles, displacements, key times, weights. */
static void write_bin(unsigned char *bin, const glb_layout *L, const float *base,
                      const uint32_t *triangles, const float *const *poses, double fps)
{
	memcpy(bin, base, 12 * L->nv);
	memcpy(bin + 12 * L->nv, triangles, 12 * L->nt);
	for (size_t f = 0; f < L->frames; f++) {
		unsigned char *t = bin + L->targets_at + 12 * L->nv * f;
		for (size_t i = 0; i < 3 * L->nv; i++) {
			float dlt = displacement(base[i], poses[f][i]);
			memcpy(t + 4 * i, &dlt, 4);
		}
	}
	for (size_t f = 0; f < L->frames; f++) {
		float t = (float)((double)f / fps);
		memcpy(bin + L->times_at + 4 * f, &t, 4);
	}
	for (size_t f = 0; f < L->frames; f++)
		for (size_t k = 0; k < L->frames; k++) {
			float w = f == k ? 1.0f : 0.0f;
			memcpy(bin + L->weights_at + 4 * (f * L->frames + k), &w, 4);
		}
}

/* The scene, the mesh with its targets and the animation. */
static void json_scene(mmsg_buf *j, const glb_layout *L, const uint64_t *pose_numbers, int linear)
{
	char num[256];
	static const char head[] =
	    "{\"asset\":{\"version\":\"2.0\",\"generator\":\"meshikd\"},\"scene\":0,"
	    "\"scenes\":[{\"nodes\":[0]}],\"nodes\":[{\"mesh\":0,\"name\":\"meshik\"}],"
	    "\"meshes\":[{\"name\":\"meshik\",\"primitives\":[{\"attributes\":{\"POSITION\":0},"
	    "\"indices\":1,\"mode\":4,\"targets\":[";
	mmsg_buf_append(j, head, sizeof head - 1);
	for (size_t f = 0; f < L->frames; f++) {
		int k = snprintf(num, sizeof num, "%s{\"POSITION\":%zu}", f ? "," : "", f + 2);
		mmsg_buf_append(j, num, (size_t)k);
	}
	mmsg_buf_append_lit(j, "]}],\"weights\":[");
	for (size_t f = 0; f < L->frames; f++) {
		if (f)
			mmsg_buf_append_lit(j, ",");
		mmsg_buf_append_lit(j, "0");
	}
	mmsg_buf_append_lit(j, "],\"extras\":{\"targetNames\":[");
	for (size_t f = 0; f < L->frames; f++) {
		int k = snprintf(num, sizeof num, "%s\"pose %llu\"", f ? "," : "",
		                 (unsigned long long)pose_numbers[f]);
		mmsg_buf_append(j, num, (size_t)k);
	}
	int k = snprintf(num, sizeof num,
	                 "]}}],\"animations\":[{\"name\":\"history\",\"samplers\":[{\"input\":%zu,"
	                 "\"output\":%zu,\"interpolation\":\"%s\"}],\"channels\":[{\"sampler\":0,"
	                 "\"target\":{\"node\":0,\"path\":\"weights\"}}]}],",
	                 L->frames + 2, L->frames + 3, linear ? "LINEAR" : "STEP");
	mmsg_buf_append(j, num, (size_t)k);
}

/* The buffer, its views and the accessors (one view per accessor). */
static void json_buffers(mmsg_buf *j, const glb_layout *L, const unsigned char *bin, double fps)
{
	char num[96];
	float mn[3], mx[3];
	size_t nv = L->nv, frames = L->frames;
	int k = snprintf(num, sizeof num, "\"buffers\":[{\"byteLength\":%zu}],\"bufferViews\":[",
	                 L->bin_len);
	mmsg_buf_append(j, num, (size_t)k);
	view_json(j, 0, 12 * nv, 34962, 1);
	view_json(j, 12 * nv, 12 * L->nt, 34963, 0);
	for (size_t f = 0; f < frames; f++)
		view_json(j, L->targets_at + 12 * nv * f, 12 * nv, 34962, 0);
	view_json(j, L->times_at, 4 * frames, 0, 0);
	view_json(j, L->weights_at, 4 * frames * frames, 0, 0);
	mmsg_buf_append_lit(j, "],\"accessors\":[");
	vec3_bounds((const float *)(const void *)bin, nv, mn, mx);
	accessor_json(j, 0, 5126, nv, "VEC3", mn, mx, 3, 1);
	accessor_json(j, 1, 5125, 3 * L->nt, "SCALAR", NULL, NULL, 0, 0);
	for (size_t f = 0; f < frames; f++) {
		vec3_bounds((const float *)(const void *)(bin + L->targets_at + 12 * nv * f), nv, mn, mx);
		accessor_json(j, (int)(f + 2), 5126, nv, "VEC3", mn, mx, 3, 0);
	}
	float t0 = 0, t1 = (float)((double)(frames - 1) / fps);
	accessor_json(j, (int)frames + 2, 5126, frames, "SCALAR", &t0, &t1, 1, 0);
	accessor_json(j, (int)frames + 3, 5126, frames * frames, "SCALAR", NULL, NULL, 0, 0);
	mmsg_buf_append_lit(j, "]}");
}

/* Header, JSON chunk (padded with spaces), BIN chunk (padded with 0). */
static void *pack_glb(const mmsg_buf *j, const unsigned char *bin, size_t bin_len, size_t *len_out)
{
	size_t jl = (j->len + 3) & ~(size_t)3, bl = (bin_len + 3) & ~(size_t)3;
	size_t total = 12 + 8 + jl + 8 + bl;
	unsigned char *out = malloc(total);
	if (!out)
		return NULL;
	memcpy(out, "glTF", 4);
	put32(out + 4, 2);
	put32(out + 8, (uint32_t)total);
	put32(out + 12, (uint32_t)jl);
	memcpy(out + 16, "JSON", 4);
	memcpy(out + 20, j->data, j->len);
	memset(out + 20 + j->len, ' ', jl - j->len);
	put32(out + 20 + jl, (uint32_t)bl);
	memcpy(out + 24 + jl, "BIN\0", 4);
	memcpy(out + 28 + jl, bin, bin_len);
	memset(out + 28 + jl + bin_len, 0, bl - bin_len);
	*len_out = total;
	return out;
}

void *mkd_gltf_animation(const double *reference, size_t nv, const uint32_t *triangles,
                         size_t nt, const float *const *poses, const uint64_t *pose_numbers,
                         size_t frames, double fps, int linear, size_t *len_out)
{
	glb_layout L = layout_of(nv, nt, frames);
	unsigned char *bin = malloc(L.bin_len + 4);
	float *base = malloc(12 * nv + 4);
	mmsg_buf j = {0};
	void *out = NULL;
	if (bin && base) {
		for (size_t i = 0; i < 3 * nv; i++)
			base[i] = (float)reference[i];
		write_bin(bin, &L, base, triangles, poses, fps);
		json_scene(&j, &L, pose_numbers, linear);
		json_buffers(&j, &L, bin, fps);
		if (!j.failed)
			out = pack_glb(&j, bin, L.bin_len, len_out);
	}
	free(bin);
	free(base);
	mmsg_buf_free(&j);
	return out;
}

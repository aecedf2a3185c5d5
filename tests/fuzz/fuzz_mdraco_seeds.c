/*
 * fuzz_mdraco_seeds.c - writes a small seed corpus for fuzz_mdraco into the
 * directory given as argv[1]: meshes (sequential, edgebreaker, with and
 * without point ids) and point clouds made by meshik's own encoder. The
 * fuzz script adds buffers made by the real draco_encoder.
 */
#include "mdraco.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>

static int put(const char *dir, const char *name, int rc, void *buf, size_t len)
{
	char path[512];
	if (rc) {
		fprintf(stderr, "seed %s: encoder failed (%d)\n", name, rc);
		return 1;
	}
	snprintf(path, sizeof path, "%s/%s", dir, name);
	FILE *f = fopen(path, "wb");
	if (!f || fwrite(buf, 1, len, f) != len) {
		fprintf(stderr, "seed %s: cannot write %s\n", name, path);
		return 1;
	}
	fclose(f);
	mdraco_free(buf);
	return 0;
}

int main(int argc, char **argv)
{
	enum { NX = 6, NY = 5, N = NX * NY, NF = 2 * (NX - 1) * (NY - 1) };
	float P[3 * N];
	uint32_t T[3 * NF];
	int32_t ids[N];
	if (argc != 2) {
		fprintf(stderr, "usage: fuzz_mdraco_seeds DIR\n");
		return 2;
	}
	for (int j = 0, v = 0; j < NY; j++)
		for (int i = 0; i < NX; i++, v++) {
			P[3 * v] = (float)i, P[3 * v + 1] = (float)j, P[3 * v + 2] = sinf((float)(i * j));
			ids[v] = N - 1 - v;
		}
	for (int j = 0, f = 0; j < NY - 1; j++)
		for (int i = 0; i < NX - 1; i++, f += 2) {
			uint32_t a = (uint32_t)(j * NX + i), b = a + 1, c = a + NX, d = c + 1;
			T[3 * f] = a, T[3 * f + 1] = b, T[3 * f + 2] = d;
			T[3 * f + 3] = a, T[3 * f + 4] = d, T[3 * f + 5] = c;
		}
	void *b;
	size_t l;
	int bad = 0;
	bad |= put(argv[1], "seq.drc", mdraco_encode_mesh(P, N, T, NF, NULL, 11, &b, &l, NULL, 0), b, l);
	bad |= put(argv[1], "seq_ids.drc", mdraco_encode_mesh(P, N, T, NF, ids, 14, &b, &l, NULL, 0), b, l);
	bad |= put(argv[1], "eb.drc", mdraco_encode_mesh_edgebreaker(P, N, T, NF, NULL, 8, &b, &l, NULL, 0), b, l);
	bad |= put(argv[1], "eb_ids.drc", mdraco_encode_mesh_edgebreaker(P, N, T, NF, ids, 14, &b, &l, NULL, 0), b, l);
	bad |= put(argv[1], "pc_ids.drc", mdraco_encode_point_cloud(P, 7, ids, 14, &b, &l, NULL, 0), b, l);
	bad |= put(argv[1], "pc.drc", mdraco_encode_point_cloud(P, N, NULL, 16, &b, &l, NULL, 0), b, l);
	return bad;
}

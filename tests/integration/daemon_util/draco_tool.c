/*
 * draco_tool.c - a helper of tests/integration/test_daemon_draco.py, built
 * by the test itself against build/libmeshikproto.a (the Draco shim). Makes
 * the Draco buffers the real draco_encoder cannot: a handle update (a point
 * cloud with a point-id attribute), a mesh whose vertices are permuted and
 * carry point ids, and a point cloud where a mesh is expected.
 *
 *   draco_tool handles OUT.drc BITS v x y z [v x y z ...]
 *   draco_tool permuted IN.obj OUT.drc BITS   vertices reversed, ids = OBJ index
 *   draco_tool cloud IN.obj OUT.drc           the OBJ's vertices as a point cloud
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "mdraco.h"

static int read_obj(const char *path, float **pos, uint32_t *nv, uint32_t **tri, uint32_t *nt)
{
	FILE *f = fopen(path, "r");
	if (!f)
		return -1;
	size_t cv = 1024, ct = 1024;
	*pos = malloc(cv * 3 * sizeof(float));
	*tri = malloc(ct * 3 * sizeof(uint32_t));
	*nv = *nt = 0;
	char line[512];
	while (fgets(line, sizeof line, f)) {
		if (line[0] == 'v' && line[1] == ' ') {
			if (*nv == cv) {
				cv *= 2;
				*pos = realloc(*pos, cv * 3 * sizeof(float));
			}
			float *p = *pos + 3 * *nv;
			if (sscanf(line + 2, "%f %f %f", &p[0], &p[1], &p[2]) == 3)
				(*nv)++;
		} else if (line[0] == 'f' && line[1] == ' ') {
			if (*nt == ct) {
				ct *= 2;
				*tri = realloc(*tri, ct * 3 * sizeof(uint32_t));
			}
			unsigned a, b, c;
			if (sscanf(line + 2, "%u %u %u", &a, &b, &c) == 3) {
				uint32_t *t = *tri + 3 * *nt;
				t[0] = a - 1;
				t[1] = b - 1;
				t[2] = c - 1;
				(*nt)++;
			}
		}
	}
	fclose(f);
	return 0;
}

static int write_file(const char *path, const void *buf, size_t len)
{
	FILE *f = fopen(path, "wb");
	if (!f || fwrite(buf, 1, len, f) != len) {
		fprintf(stderr, "cannot write %s\n", path);
		return 1;
	}
	fclose(f);
	return 0;
}

int main(int argc, char **argv)
{
	char err[256];
	void *out = NULL;
	size_t len = 0;
	if (argc >= 4 && !strcmp(argv[1], "handles")) {
		int n = (argc - 4) / 4;
		float *p = malloc((size_t)(3 * n + 1) * sizeof(float));
		int32_t *ids = malloc((size_t)(n + 1) * sizeof(int32_t));
		for (int i = 0; i < n; i++) {
			ids[i] = atoi(argv[4 + 4 * i]);
			for (int k = 0; k < 3; k++)
				p[3 * i + k] = strtof(argv[5 + 4 * i + k], NULL);
		}
		if (mdraco_encode_point_cloud(p, (uint32_t)n, ids, atoi(argv[3]), &out, &len, err, sizeof err)) {
			fprintf(stderr, "%s\n", err);
			return 1;
		}
		return write_file(argv[2], out, len);
	}
	if (argc == 5 && !strcmp(argv[1], "permuted")) {
		float *pos;
		uint32_t nv, nt, *tri;
		if (read_obj(argv[2], &pos, &nv, &tri, &nt))
			return 1;
		float *pp = malloc(3 * (size_t)nv * sizeof(float));
		int32_t *ids = malloc((size_t)nv * sizeof(int32_t));
		uint32_t *tt = malloc(3 * (size_t)nt * sizeof(uint32_t));
		for (uint32_t i = 0; i < nv; i++) { /* new point j = old vertex nv-1-j */
			uint32_t old = nv - 1 - i;
			memcpy(pp + 3 * i, pos + 3 * old, 3 * sizeof(float));
			ids[i] = (int32_t)old;
		}
		for (uint32_t i = 0; i < 3 * nt; i++)
			tt[i] = nv - 1 - tri[i];
		if (mdraco_encode_mesh(pp, nv, tt, nt, ids, atoi(argv[4]), &out, &len, err, sizeof err)) {
			fprintf(stderr, "%s\n", err);
			return 1;
		}
		return write_file(argv[3], out, len);
	}
	if (argc == 4 && !strcmp(argv[1], "cloud")) {
		float *pos;
		uint32_t nv, nt, *tri;
		if (read_obj(argv[2], &pos, &nv, &tri, &nt))
			return 1;
		if (mdraco_encode_point_cloud(pos, nv, NULL, 14, &out, &len, err, sizeof err)) {
			fprintf(stderr, "%s\n", err);
			return 1;
		}
		return write_file(argv[3], out, len);
	}
	fprintf(stderr, "usage: see the top of draco_tool.c\n");
	return 2;
}

/*
 * mmsg.c - the JSON messages of PROTOCOL.md (API and contracts in mmsg.h).
 *
 * Design: input goes through cJSON (a tree is the easiest thing to
 * validate member by member with precise messages), output does not: the
 * server messages are written straight into a growable text buffer, so
 * each number is printed with a precision chosen for what it means
 * (%.17g round-trips a double, %.9g a float32) instead of cJSON's own
 * choice, and large position arrays cost no tree of nodes. One string
 * escaper serves every writer, and it never emits invalid UTF-8 or
 * unescaped control characters whatever bytes it is given (client names
 * come from URLs).
 *
 * Validation of a handle list runs in one pass over the entries (shape,
 * integer vertex in range, three finite numbers), then a duplicate check
 * by sorting (vertex, entry index) pairs, so it is O(n log n) and names
 * both entries of a duplicate.
 */
#include "mmsg.h"

#include <inttypes.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* ------------------------------------------------------------------------ */
/* errors                                                                   */
/* ------------------------------------------------------------------------ */

static int set_err(mmsg_error *e, const char *code, int status, const char *fmt, ...)
{
	va_list ap;
	if (!e)
		return -1;
	e->code = code;
	e->status = status;
	va_start(ap, fmt);
	vsnprintf(e->message, sizeof e->message, fmt, ap);
	va_end(ap);
	return -1;
}

#define BAD_REQUEST(e, ...) set_err((e), "bad_request", 400, __VA_ARGS__)
#define INVALID_HANDLES(e, ...) set_err((e), "invalid_handles", 422, __VA_ARGS__)
#define LIMIT(e, ...) set_err((e), "limit_exceeded", 422, __VA_ARGS__)
#define NO_MEMORY(e) set_err((e), "internal", 500, "out of memory")

/* ------------------------------------------------------------------------ */
/* parsing                                                                  */
/* ------------------------------------------------------------------------ */

/* Reads a vertex index; name[index] names it in messages ("handles[3]";
 * formatted only on error, this runs once per handle). */
static int parse_vertex(const cJSON *v, const mmsg_limits *lim, const char *name, size_t index,
                        uint32_t *out, mmsg_error *err)
{
	double d;
	if (!v)
		return BAD_REQUEST(err, "%s[%zu]: \"vertex\" is missing", name, index);
	if (!cJSON_IsNumber(v))
		return BAD_REQUEST(err, "%s[%zu]: vertex must be a number", name, index);
	d = v->valuedouble;
	if (!isfinite(d) || d != floor(d))
		return INVALID_HANDLES(err, "%s[%zu]: vertex %.17g is not an integer", name, index, d);
	if (d < 0)
		return INVALID_HANDLES(err, "%s[%zu]: vertex %.17g is negative", name, index, d);
	if (d > 4294967295.0)
		return INVALID_HANDLES(err, "%s[%zu]: vertex %.17g is too large", name, index, d);
	if (lim && lim->vertex_count && d >= (double)lim->vertex_count)
		return INVALID_HANDLES(err, "%s[%zu]: vertex %.0f is out of range (model has %" PRIu32 " vertices)",
		                       name, index, d, lim->vertex_count);
	*out = (uint32_t)d;
	return 0;
}

typedef struct vtx_index {
	uint32_t vertex;
	size_t index;
} vtx_index;

static int cmp_vtx_index(const void *a, const void *b)
{
	const vtx_index *x = a, *y = b;
	if (x->vertex != y->vertex)
		return x->vertex < y->vertex ? -1 : 1;
	return x->index < y->index ? -1 : x->index > y->index;
}

/* Finds a duplicate in v[0..n): returns 1 and the two entry indices
 * (first < second, second minimal over all duplicates), 0 if none,
 * -1 out of memory. */
static int find_duplicate(const uint32_t *v, size_t n, size_t *first, size_t *second)
{
	vtx_index *s;
	int found = 0;
	if (n < 2)
		return 0;
	s = malloc(n * sizeof *s);
	if (!s)
		return -1;
	for (size_t i = 0; i < n; i++) {
		s[i].vertex = v[i];
		s[i].index = i;
	}
	qsort(s, n, sizeof *s, cmp_vtx_index);
	for (size_t i = 1, run_start = 0; i < n; i++) {
		if (s[i].vertex != s[i - 1].vertex) {
			run_start = i;
			continue;
		}
		/* s[i] repeats s[run_start], the run's earliest entry */
		if (!found || s[i].index < *second) {
			*first = s[run_start].index;
			*second = s[i].index;
			found = 1;
		}
	}
	free(s);
	return found;
}

static int parse_handles_named(const cJSON *array, const mmsg_limits *lim,
                               const char *name, mmsg_handles *out, mmsg_error *err)
{
	size_t n, i = 0, a, b;
	const cJSON *item;
	int dup;

	memset(out, 0, sizeof *out);
	if (!cJSON_IsArray(array))
		return BAD_REQUEST(err, "\"%s\" must be an array of {\"vertex\": i, \"position\": [x, y, z]}", name);
	n = (size_t)cJSON_GetArraySize(array);
	if (lim && lim->max_handles && n > lim->max_handles)
		return LIMIT(err, "\"%s\" has %zu entries (limit %zu)", name, n, lim->max_handles);
	if (n == 0)
		return 0;
	out->vertices = malloc(n * sizeof *out->vertices);
	out->positions = malloc(3 * n * sizeof *out->positions);
	if (!out->vertices || !out->positions) {
		mmsg_handles_free(out);
		return NO_MEMORY(err);
	}
	cJSON_ArrayForEach(item, array) {
		const cJSON *pos, *c;
		int k = 0;
		if (!cJSON_IsObject(item)) {
			mmsg_handles_free(out);
			return BAD_REQUEST(err, "%s[%zu]: must be an object {\"vertex\": i, \"position\": [x, y, z]}", name, i);
		}
		if (parse_vertex(cJSON_GetObjectItemCaseSensitive(item, "vertex"), lim, name, i,
		                 &out->vertices[i], err) != 0) {
			mmsg_handles_free(out);
			return -1;
		}
		pos = cJSON_GetObjectItemCaseSensitive(item, "position");
		if (!cJSON_IsArray(pos) || cJSON_GetArraySize(pos) != 3) {
			mmsg_handles_free(out);
			return BAD_REQUEST(err, "%s[%zu]: \"position\" must be an array of 3 numbers", name, i);
		}
		cJSON_ArrayForEach(c, pos) {
			if (!cJSON_IsNumber(c)) {
				mmsg_handles_free(out);
				return BAD_REQUEST(err, "%s[%zu]: \"position\" must be an array of 3 numbers", name, i);
			}
			if (!isfinite(c->valuedouble)) {
				mmsg_handles_free(out);
				return INVALID_HANDLES(err, "%s[%zu]: position component %d is not finite", name, i, k);
			}
			out->positions[3 * i + (size_t)k] = c->valuedouble;
			k++;
		}
		i++;
	}
	out->count = n;
	dup = find_duplicate(out->vertices, n, &a, &b);
	if (dup != 0) {
		uint32_t v = out->vertices[b];
		mmsg_handles_free(out);
		if (dup < 0)
			return NO_MEMORY(err);
		return INVALID_HANDLES(err, "%s[%zu]: vertex %" PRIu32 " is already a handle (%s[%zu])",
		                       name, b, v, name, a);
	}
	return 0;
}

int mmsg_parse_handles(const cJSON *array, const mmsg_limits *lim,
                       mmsg_handles *out, mmsg_error *err)
{
	if (!out)
		return set_err(err, "internal", 500, "mmsg_parse_handles: out is NULL");
	return parse_handles_named(array, lim, "handles", out, err);
}

void mmsg_handles_free(mmsg_handles *h)
{
	if (!h)
		return;
	free(h->vertices);
	free(h->positions);
	memset(h, 0, sizeof *h);
}

static int parse_remove(const cJSON *array, const mmsg_limits *lim, mmsg_client_msg *m,
                        mmsg_error *err)
{
	size_t n, i = 0, a, b;
	const cJSON *item;
	int dup;

	if (!cJSON_IsArray(array))
		return BAD_REQUEST(err, "\"remove\" must be an array of vertex indices");
	n = (size_t)cJSON_GetArraySize(array);
	if (lim && lim->max_handles && n > lim->max_handles)
		return LIMIT(err, "\"remove\" has %zu entries (limit %zu)", n, lim->max_handles);
	if (n == 0)
		return 0;
	m->remove = malloc(n * sizeof *m->remove);
	if (!m->remove)
		return NO_MEMORY(err);
	cJSON_ArrayForEach(item, array) {
		if (parse_vertex(item, lim, "remove", i, &m->remove[i], err) != 0)
			return -1;
		i++;
	}
	m->remove_count = n;
	dup = find_duplicate(m->remove, n, &a, &b);
	if (dup < 0)
		return NO_MEMORY(err);
	if (dup)
		return INVALID_HANDLES(err, "remove[%zu]: vertex %" PRIu32 " is listed twice (remove[%zu])",
		                       b, m->remove[b], a);
	return 0;
}

/* A vertex both set and removed: reports the first such "set" entry. */
static int check_set_remove_disjoint(const mmsg_client_msg *m, mmsg_error *err)
{
	uint32_t *all;
	size_t n = m->set.count + m->remove_count, a, b;
	int dup;
	if (m->set.count == 0 || m->remove_count == 0)
		return 0;
	all = malloc(n * sizeof *all);
	if (!all)
		return NO_MEMORY(err);
	memcpy(all, m->set.vertices, m->set.count * sizeof *all);
	memcpy(all + m->set.count, m->remove, m->remove_count * sizeof *all);
	dup = find_duplicate(all, n, &a, &b);
	free(all);
	if (dup < 0)
		return NO_MEMORY(err);
	if (dup) /* each list has no duplicate of its own, so a is in set, b in remove */
		return INVALID_HANDLES(err, "set[%zu]: vertex %" PRIu32 " is also in remove[%zu]",
		                       a, m->set.vertices[a], b - m->set.count);
	return 0;
}

int mmsg_parse_client(const char *text, size_t len, const mmsg_limits *lim,
                      mmsg_client_msg *out, mmsg_error *err)
{
	cJSON *root;
	const cJSON *type, *seq;
	int r = -1;

	if (!out)
		return set_err(err, "internal", 500, "mmsg_parse_client: out is NULL");
	memset(out, 0, sizeof *out);
	if (!text)
		return set_err(err, "invalid_json", 400, "empty message");
	{
		/* cJSON stops after the first value: anything but whitespace
		 * after it makes the message invalid JSON too */
		const char *end = NULL;
		root = cJSON_ParseWithLengthOpts(text, len, &end, 0);
		if (!root)
			return set_err(err, "invalid_json", 400, "the message is not valid JSON");
		while (end && end < text + len && (*end == ' ' || *end == '\t' || *end == '\n' || *end == '\r'))
			end++;
		if (!end || end != text + len) {
			cJSON_Delete(root);
			return set_err(err, "invalid_json", 400, "the message is not valid JSON (text after the value)");
		}
	}
	if (!cJSON_IsObject(root)) {
		BAD_REQUEST(err, "a message must be a JSON object");
		goto done;
	}
	seq = cJSON_GetObjectItemCaseSensitive(root, "seq");
	if (seq) {
		double d = cJSON_IsNumber(seq) ? seq->valuedouble : -1;
		if (!(d >= 0 && d <= 4294967295.0 && d == floor(d))) {
			BAD_REQUEST(err, "\"seq\" must be an integer from 0 to 4294967295");
			goto done;
		}
		out->seq = (uint32_t)d;
	}
	type = cJSON_GetObjectItemCaseSensitive(root, "type");
	if (!cJSON_IsString(type) || !type->valuestring) {
		BAD_REQUEST(err, "\"type\" must be a string (\"update\" or \"replace\")");
		goto done;
	}
	if (strcmp(type->valuestring, "update") == 0) {
		const cJSON *set = cJSON_GetObjectItemCaseSensitive(root, "set");
		const cJSON *rem = cJSON_GetObjectItemCaseSensitive(root, "remove");
		out->type = MMSG_UPDATE;
		if (set && !cJSON_IsNull(set) && parse_handles_named(set, lim, "set", &out->set, err) != 0)
			goto done;
		if (rem && !cJSON_IsNull(rem) && parse_remove(rem, lim, out, err) != 0)
			goto done;
		if (check_set_remove_disjoint(out, err) != 0)
			goto done;
	} else if (strcmp(type->valuestring, "replace") == 0) {
		const cJSON *h = cJSON_GetObjectItemCaseSensitive(root, "handles");
		out->type = MMSG_REPLACE;
		if (!h) {
			BAD_REQUEST(err, "\"replace\" needs \"handles\"");
			goto done;
		}
		if (parse_handles_named(h, lim, "handles", &out->set, err) != 0)
			goto done;
	} else {
		BAD_REQUEST(err, "unknown message type (expected \"update\" or \"replace\")");
		goto done;
	}
	r = 0;
done:
	cJSON_Delete(root);
	if (r != 0) {
		uint32_t s = out->seq;
		mmsg_client_msg_free(out);
		out->seq = s;
	}
	return r;
}

void mmsg_client_msg_free(mmsg_client_msg *m)
{
	if (!m)
		return;
	mmsg_handles_free(&m->set);
	free(m->remove);
	memset(m, 0, sizeof *m);
}

/* ------------------------------------------------------------------------ */
/* output buffer                                                            */
/* ------------------------------------------------------------------------ */

static int buf_reserve(mmsg_buf *b, size_t extra)
{
	size_t cap;
	char *d;
	if (b->failed)
		return -1;
	if (extra >= SIZE_MAX - b->len) {
		b->failed = 1;
		return -1;
	}
	if (b->len + extra + 1 <= b->capacity)
		return 0;
	cap = b->capacity ? b->capacity : 256;
	while (cap < b->len + extra + 1)
		cap = cap > SIZE_MAX / 2 ? SIZE_MAX : cap * 2;
	d = realloc(b->data, cap);
	if (!d) {
		b->failed = 1;
		return -1;
	}
	b->data = d;
	b->capacity = cap;
	return 0;
}

void mmsg_buf_reset(mmsg_buf *b)
{
	if (!b)
		return;
	b->len = 0;
	b->failed = 0;
	if (b->data)
		b->data[0] = '\0';
}

void mmsg_buf_free(mmsg_buf *b)
{
	if (!b)
		return;
	free(b->data);
	memset(b, 0, sizeof *b);
}

void mmsg_buf_append(mmsg_buf *b, const char *s, size_t n)
{
	if (!b || buf_reserve(b, n) != 0)
		return;
	if (n)
		memcpy(b->data + b->len, s, n);
	b->len += n;
	b->data[b->len] = '\0';
}

static void buf_puts(mmsg_buf *b, const char *s)
{
	mmsg_buf_append(b, s, strlen(s));
}

static void buf_printf(mmsg_buf *b, const char *fmt, ...)
{
	char tmp[64];
	va_list ap;
	int n;
	va_start(ap, fmt);
	n = vsnprintf(tmp, sizeof tmp, fmt, ap);
	va_end(ap);
	if (n > 0)
		mmsg_buf_append(b, tmp, (size_t)n < sizeof tmp ? (size_t)n : sizeof tmp - 1);
}

/* Length of the valid UTF-8 sequence at s[0..n), or 0 if invalid. */
static size_t utf8_seq(const unsigned char *s, size_t n)
{
	unsigned char c = s[0], lo = 0x80, hi = 0xBF;
	size_t need;
	if (c < 0x80)
		return 1;
	if (c >= 0xC2 && c <= 0xDF)
		need = 1;
	else if (c >= 0xE0 && c <= 0xEF) {
		need = 2;
		if (c == 0xE0)
			lo = 0xA0;
		else if (c == 0xED)
			hi = 0x9F;
	} else if (c >= 0xF0 && c <= 0xF4) {
		need = 3;
		if (c == 0xF0)
			lo = 0x90;
		else if (c == 0xF4)
			hi = 0x8F;
	} else
		return 0;
	if (n < need + 1)
		return 0;
	for (size_t i = 1; i <= need; i++) {
		if (s[i] < lo || s[i] > hi)
			return 0;
		lo = 0x80;
		hi = 0xBF;
	}
	return need + 1;
}

void mmsg_json_string(mmsg_buf *b, const char *s)
{
	const unsigned char *p = (const unsigned char *)s;
	size_t n, i = 0, run = 0;
	if (!s) {
		buf_puts(b, "null");
		return;
	}
	n = strlen(s);
	buf_puts(b, "\"");
	while (i < n) {
		unsigned char c = p[i];
		const char *esc = NULL;
		char u[8];
		size_t k;
		if (c >= 0x20 && c != '"' && c != '\\' && c < 0x80) {
			i++;
			run++;
			continue;
		}
		if (c >= 0x80 && (k = utf8_seq(p + i, n - i)) > 0) {
			i += k;
			run += k;
			continue;
		}
		/* flush the plain run before the byte that needs escaping */
		mmsg_buf_append(b, s + i - run, run);
		run = 0;
		switch (c) {
		case '"': esc = "\\\""; break;
		case '\\': esc = "\\\\"; break;
		case '\n': esc = "\\n"; break;
		case '\r': esc = "\\r"; break;
		case '\t': esc = "\\t"; break;
		case '\b': esc = "\\b"; break;
		case '\f': esc = "\\f"; break;
		default:
			if (c < 0x20) {
				snprintf(u, sizeof u, "\\u%04x", c);
				esc = u;
			} else {
				esc = "\\ufffd"; /* an invalid UTF-8 byte */
			}
		}
		buf_puts(b, esc);
		i++;
	}
	mmsg_buf_append(b, s + i - run, run);
	buf_puts(b, "\"");
}

/*
 * Number output. printf's "%.17g" always round-trips a double but writes
 * 0.1 as 0.10000000000000001, and the obvious fix (try %.15g, %.16g, read
 * each back with strtod) costs three printf and two strtod calls a number,
 * about 3 us: 1 s for a 100k-vertex mesh. Instead: format once at full
 * precision (%.17g, or %.9g for float32 data), take its decimal digits as
 * an integer D and exponent E (value = D * 10^E), round D to fewer digits
 * and check whether that reads back as the same value. The check is exact
 * and cheap when D < 2^53 and |E| <= 22 (D and 10^|E| are then exact
 * doubles and one IEEE multiplication or division rounds correctly, the
 * same result strtod gives: Clinger's fast path); otherwise strtod decides.
 * Rounding the 17-digit string instead of v would round twice when the
 * string ends in a 5 exactly (a tie in the string, not in v); only then is
 * printf asked to round v itself. The result is what the %.15g/%.16g/%.17g
 * search gives, in a third of the time, and it always reads back exactly.
 */
typedef struct decimal {
	int neg;
	uint64_t digits; /* no trailing zeros unless 0 */
	int count;       /* number of digits of `digits` */
	int exp;         /* value = digits * 10^exp */
} decimal;

static const double pow10_exact[23] = {
	1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11,
	1e12, 1e13, 1e14, 1e15, 1e16, 1e17, 1e18, 1e19, 1e20, 1e21, 1e22};

static int count_digits(uint64_t d)
{
	int n = 1;
	while (d >= 10) {
		d /= 10;
		n++;
	}
	return n;
}

static void strip_zeros(decimal *d)
{
	if (d->digits == 0) {
		d->count = 1;
		d->exp = 0;
		return;
	}
	while (d->digits % 10 == 0) {
		d->digits /= 10;
		d->exp++;
	}
	d->count = count_digits(d->digits);
}

/* Parses printf %g output ("-1.25e-07", "123.5", "0.00042", "1e+20"). */
static int parse_g(const char *s, decimal *d)
{
	int n = 0, frac = 0, seen_point = 0, e = 0, eneg = 0;
	d->neg = 0;
	d->digits = 0;
	if (*s == '-') {
		d->neg = 1;
		s++;
	}
	for (; *s && *s != 'e'; s++) {
		if (*s == '.') {
			seen_point = 1;
			continue;
		}
		if (*s < '0' || *s > '9' || n >= 19)
			return -1;
		if (d->digits || *s != '0')
			n++;
		d->digits = d->digits * 10 + (uint64_t)(*s - '0');
		frac += seen_point;
	}
	if (*s == 'e') {
		s++;
		if (*s == '-' || *s == '+')
			eneg = *s++ == '-';
		for (; *s; s++) {
			if (*s < '0' || *s > '9' || e > 10000)
				return -1;
			e = e * 10 + (*s - '0');
		}
	}
	d->exp = (eneg ? -e : e) - frac;
	strip_zeros(d);
	return 0;
}

/* Rounds d to at most `keep` significant digits, half up (which depends
 * only on the first dropped digit). */
static decimal round_to(decimal d, int keep)
{
	uint64_t first_dropped;
	if (d.count <= keep)
		return d;
	for (int i = d.count - keep; i > 1; i--) {
		d.digits /= 10;
		d.exp++;
	}
	first_dropped = d.digits % 10;
	d.digits = d.digits / 10 + (first_dropped >= 5);
	d.exp++;
	strip_zeros(&d);
	return d;
}

/* Writes d as "%.<precision>g" would: exponent form for scientific
 * exponents < -4 or >= precision, else plain ("123.45", "0.001", "1200").
 * out needs 48 bytes. */
static void format_decimal(char *out, const decimal *d, int precision)
{
	char dig[24];
	int n = snprintf(dig, sizeof dig, "%" PRIu64, d->digits);
	int x = d->exp + n - 1; /* scientific exponent */
	char *o = out;
	if (d->neg)
		*o++ = '-';
	if (d->digits == 0) {
		*o++ = '0';
	} else if (x < -4 || x >= precision) {
		*o++ = dig[0];
		if (n > 1) {
			*o++ = '.';
			memcpy(o, dig + 1, (size_t)n - 1);
			o += n - 1;
		}
		o += sprintf(o, "e%c%02d", x < 0 ? '-' : '+', x < 0 ? -x : x);
	} else if (d->exp >= 0) {
		memcpy(o, dig, (size_t)n);
		o += n;
		for (int i = 0; i < d->exp; i++)
			*o++ = '0';
	} else if (x >= 0) {
		memcpy(o, dig, (size_t)x + 1);
		o += x + 1;
		*o++ = '.';
		memcpy(o, dig + x + 1, (size_t)(n - x - 1));
		o += n - x - 1;
	} else {
		*o++ = '0';
		*o++ = '.';
		for (int i = 0; i < -x - 1; i++)
			*o++ = '0';
		memcpy(o, dig, (size_t)n);
		o += n;
	}
	*o = '\0';
}

/* Reads d back as a double exactly as strtod would, when that is cheap
 * (D < 2^53, |E| <= 22); returns 0 otherwise. */
static int fast_value(const decimal *d, double *out)
{
	double v;
	if (d->digits >= (1ull << 53) || d->exp < -22 || d->exp > 22)
		return 0;
	v = (double)d->digits;
	v = d->exp >= 0 ? v * pow10_exact[d->exp] : v / pow10_exact[-d->exp];
	*out = d->neg ? -v : v;
	return 1;
}

static void json_number(mmsg_buf *b, double v, int precision)
{
	char full[40], cand[48];
	decimal d;
	int is_float = precision == MMSG_PREC_FLOAT;
	if (!isfinite(v)) {
		buf_puts(b, "null");
		return;
	}
	snprintf(full, sizeof full, "%.*g", precision, v);
	if ((precision == MMSG_PREC_DOUBLE || is_float) && parse_g(full, &d) == 0) {
		for (int keep = is_float ? 6 : 15; keep < d.count; keep++) {
			decimal r;
			double back;
			int formatted = 0;
			if (d.count == keep + 1 && d.digits % 10 == 5) {
				/* a tie in the string, not necessarily in v: let
				 * printf round v itself to `keep` digits */
				int n = snprintf(cand, sizeof cand, "%.*g", keep, v);
				if (n < 0 || (size_t)n >= sizeof cand || parse_g(cand, &r) != 0)
					break;
			} else {
				r = round_to(d, keep);
			}
			if (!fast_value(&r, &back)) {
				format_decimal(cand, &r, keep);
				back = strtod(cand, NULL);
				formatted = 1;
			}
			if (is_float ? (float)back == (float)v : back == v) {
				if (!formatted)
					format_decimal(cand, &r, keep);
				buf_puts(b, cand);
				return;
			}
		}
		if (d.count < precision) {
			/* full precision had trailing zeros: write it as %.<n>g
			 * with n its real digit count would ("1.5e+16", not
			 * "15000000000000000") */
			int base = is_float ? 6 : 15;
			format_decimal(cand, &d, d.count > base ? d.count : base);
			buf_puts(b, cand);
			return;
		}
	}
	buf_puts(b, full);
}

void mmsg_json_doubles(mmsg_buf *b, const double *v, size_t n, int precision)
{
	if (precision < 1 || precision > 17)
		precision = MMSG_PREC_DOUBLE;
	buf_puts(b, "[");
	for (size_t i = 0; i < n; i++) {
		if (i)
			buf_puts(b, ",");
		json_number(b, v[i], precision);
	}
	buf_puts(b, "]");
}

void mmsg_json_error_object(mmsg_buf *b, const char *code, const char *message)
{
	buf_puts(b, "{\"code\":");
	mmsg_json_string(b, code);
	buf_puts(b, ",\"message\":");
	mmsg_json_string(b, message);
	buf_puts(b, "}");
}

void mmsg_json_handles(mmsg_buf *b, const mmsg_handle_list *h)
{
	buf_puts(b, "[");
	for (size_t i = 0; h && i < h->count; i++) {
		buf_printf(b, "%s{\"vertex\":%" PRIu32 ",\"position\":", i ? "," : "", h->vertices[i]);
		mmsg_json_doubles(b, h->positions + 3 * i, 3, MMSG_PREC_DOUBLE);
		if (h->owners && h->owners[i]) {
			buf_puts(b, ",\"owner\":");
			mmsg_json_string(b, h->owners[i]);
		}
		buf_puts(b, "}");
	}
	buf_puts(b, "]");
}

/* ------------------------------------------------------------------------ */
/* builders                                                                 */
/* ------------------------------------------------------------------------ */

static int handle_list_ok(const mmsg_handle_list *h)
{
	return h->count == 0 || (h->vertices && h->positions);
}

static int finish(mmsg_buf *b)
{
	return b->failed ? -1 : 0;
}

static void key(mmsg_buf *b, const char *k)
{
	buf_puts(b, ",\"");
	buf_puts(b, k);
	buf_puts(b, "\":");
}

int mmsg_build_welcome(mmsg_buf *out, const mmsg_welcome *w)
{
	if (!out || !w || !handle_list_ok(&w->handles) || (w->weight_count && !w->weights) ||
	    (w->client_count && !w->clients) || (!w->quant_min != !w->quant_max))
		return -1;
	mmsg_buf_reset(out);
	buf_puts(out, "{\"type\":\"welcome\"");
	key(out, "client");
	mmsg_json_string(out, w->client);
	key(out, "session");
	mmsg_json_string(out, w->session);
	key(out, "model");
	mmsg_json_string(out, w->model);
	key(out, "mode");
	mmsg_json_string(out, w->mode);
	key(out, "pose");
	buf_printf(out, "%" PRIu64, w->pose);
	key(out, "handles");
	mmsg_json_handles(out, &w->handles);
	key(out, "weights");
	mmsg_json_doubles(out, w->weights, w->weight_count, MMSG_PREC_DOUBLE);
	key(out, "clients");
	buf_puts(out, "[");
	for (size_t i = 0; i < w->client_count; i++) {
		buf_puts(out, i ? ",{\"id\":" : "{\"id\":");
		mmsg_json_string(out, w->clients[i].id);
		buf_puts(out, ",\"name\":");
		mmsg_json_string(out, w->clients[i].name ? w->clients[i].name : "");
		buf_puts(out, "}");
	}
	buf_puts(out, "]");
	if (w->role) {
		key(out, "role");
		mmsg_json_string(out, w->role);
	}
	if (w->replica) {
		key(out, "replica");
		mmsg_json_string(out, w->replica);
	}
	if (w->quant_min) {
		key(out, "quant_box");
		mmsg_json_quant_box(out, w->quant_min, w->quant_max);
	}
	buf_puts(out, "}");
	return finish(out);
}

void mmsg_json_quant_box(mmsg_buf *b, const float min[3], const float max[3])
{
	double lo[3], hi[3];
	for (int a = 0; a < 3; a++) {
		lo[a] = min[a];
		hi[a] = max[a];
	}
	buf_puts(b, "{\"min\":");
	mmsg_json_doubles(b, lo, 3, MMSG_PREC_DOUBLE);
	buf_puts(b, ",\"max\":");
	mmsg_json_doubles(b, hi, 3, MMSG_PREC_DOUBLE);
	buf_puts(b, "}");
}

int mmsg_build_join(mmsg_buf *out, const char *id, const char *name)
{
	if (!out)
		return -1;
	mmsg_buf_reset(out);
	buf_puts(out, "{\"type\":\"join\",\"client\":{\"id\":");
	mmsg_json_string(out, id);
	buf_puts(out, ",\"name\":");
	mmsg_json_string(out, name ? name : "");
	buf_puts(out, "}}");
	return finish(out);
}

int mmsg_build_leave(mmsg_buf *out, const char *id)
{
	if (!out)
		return -1;
	mmsg_buf_reset(out);
	buf_puts(out, "{\"type\":\"leave\",\"client\":");
	mmsg_json_string(out, id);
	buf_puts(out, "}");
	return finish(out);
}

void mmsg_json_region_weights(mmsg_buf *b, const double *w, size_t regions, size_t count)
{
	buf_puts(b, "[");
	for (size_t k = 0; k < regions; k++) {
		if (k) buf_puts(b, ",");
		mmsg_json_doubles(b, w + k * count, count, MMSG_PREC_DOUBLE);
	}
	buf_puts(b, "]");
}

int mmsg_build_solved(mmsg_buf *out, const mmsg_solved *s)
{
	return mmsg_build_solved_regions(out, s, NULL, 0);
}

int mmsg_build_solved_regions(mmsg_buf *out, const mmsg_solved *s, const double *region_weights,
                              size_t region_count)
{
	if (!out || !s || !handle_list_ok(&s->handles) || (s->weight_count && !s->weights) ||
	    (s->answer_count && !s->answers) || (region_count && !region_weights))
		return -1;
	mmsg_buf_reset(out);
	buf_puts(out, "{\"type\":\"solved\"");
	key(out, "pose");
	buf_printf(out, "%" PRIu64, s->pose);
	key(out, "seq");
	buf_printf(out, "%" PRIu32, s->seq);
	key(out, "answers");
	buf_puts(out, "[");
	for (size_t i = 0; i < s->answer_count; i++) {
		buf_puts(out, i ? ",{\"client\":" : "{\"client\":");
		mmsg_json_string(out, s->answers[i].client);
		buf_printf(out, ",\"seq\":%" PRIu32 "}", s->answers[i].seq);
	}
	buf_puts(out, "]");
	key(out, "iterations");
	buf_printf(out, "%d", s->iterations);
	if (s->converged != -1) {
		key(out, "converged");
		buf_puts(out, s->converged ? "true" : "false");
		key(out, "residual");
		json_number(out, s->residual, MMSG_PREC_DOUBLE);
	}
	key(out, "weights");
	mmsg_json_doubles(out, s->weights, s->weight_count, MMSG_PREC_DOUBLE);
	if (region_count) {
		key(out, "region_weights");
		mmsg_json_region_weights(out, region_weights, region_count, s->weight_count);
	}
	key(out, "solve_ms");
	if (isfinite(s->solve_ms))
		buf_printf(out, "%.3f", s->solve_ms);
	else
		buf_puts(out, "null");
	if (s->factor) {
		key(out, "factor");
		mmsg_json_string(out, s->factor);
	}
	key(out, "handles");
	mmsg_json_handles(out, &s->handles);
	buf_puts(out, "}");
	return finish(out);
}

int mmsg_build_ws_error(mmsg_buf *out, uint32_t seq, const char *code, const char *message)
{
	if (!out)
		return -1;
	mmsg_buf_reset(out);
	buf_printf(out, "{\"type\":\"error\",\"seq\":%" PRIu32 ",\"error\":", seq);
	mmsg_json_error_object(out, code, message);
	buf_puts(out, "}");
	return finish(out);
}

int mmsg_build_http_error(mmsg_buf *out, const char *code, const char *message)
{
	if (!out)
		return -1;
	mmsg_buf_reset(out);
	buf_puts(out, "{\"error\":");
	mmsg_json_error_object(out, code, message);
	buf_puts(out, "}");
	return finish(out);
}

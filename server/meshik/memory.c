/*
 * memory.c - large buffers on transparent huge pages.
 *
 * A cold first pose touches tens of megabytes for the first time: the
 * factor, the full iteration's 3 (ne + 1)-column blocks and the work
 * space's rows (about 70 MB on the elephant with 10 examples). On the
 * development machine (a virtual machine) each 4 KiB page's first touch is
 * a fault of about 15 us: 64 MB took 250 ms to touch the first time, 3 ms
 * the second, and 6 ms on 2 MiB pages. The fault bill was most of the gap
 * between a cold pose and the floor's (which, repeating its factorization,
 * reuses memory already touched).
 *
 * So a buffer of 2 MiB or more starts on a 2 MiB boundary and its whole
 * 2 MiB pages are marked MADV_HUGEPAGE: the kernel faults them in 2 MiB at
 * a time where transparent huge pages are enabled ("always" or
 * "madvise"), and nothing changes where they are not. The tail past the
 * last whole huge page stays on ordinary pages, so a buffer never holds
 * more resident memory than it would have (a session's factor on a mesh
 * like the horse's, under 2 MiB an array, is not touched at all). Every
 * buffer is freed with free().
 */
#include "core.h"

#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>

#define MK_HUGE_PAGE ((size_t)2 << 20)

void *mk_big_alloc(size_t bytes)
{
	if (bytes < MK_HUGE_PAGE)
		return malloc(bytes);
	void *p = NULL; /* (posix_memalign: C11's aligned_alloc wants a size that is a multiple of the alignment) */
	if (posix_memalign(&p, MK_HUGE_PAGE, bytes) != 0)
		return NULL;
#ifdef MADV_HUGEPAGE
	if (p)
		(void)madvise(p, bytes & ~(MK_HUGE_PAGE - 1), MADV_HUGEPAGE); /* advice: refused, pages stay small */
#endif
	return p;
}

void *mk_big_calloc(size_t count, size_t size)
{
	if (size && count > (size_t)-1 / size)
		return NULL;
	size_t bytes = count * size;
	if (bytes < MK_HUGE_PAGE)
		return calloc(count, size);
	void *p = mk_big_alloc(bytes);
	if (p)
		memset(p, 0, bytes);
	return p;
}

void meshik_memory_use_huge_pages(void)
{
	SuiteSparse_config.malloc_func = mk_big_alloc;
	SuiteSparse_config.calloc_func = mk_big_calloc;
}

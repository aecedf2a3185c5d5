# meshik - top-level build.
#
#   make            build everything into build/
#   make deps       install the Debian packages meshik needs (only what is missing)
#   make test       deps + build + the whole test suite (ends "N passed, N failed")
#   make demo       deps + build + start meshikd with a built-in example model
#   make bench      benchmark tables (paper figures beside ours); needs ../shared/data
#   make san        the same build with ASan + UBSan into build-san/
#   make fuzz       every libFuzzer target for FUZZ_SECONDS (300) each; crashes
#                   in tests/artifacts/fuzz/ (make test runs them ~20 s each)
#
# Sources are found by wildcard so that adding a file to a module needs no
# edit here: server/meshik/*.c is the solver library, proto/*.c (+ *.cc, the
# Draco shim) the wire protocol, server/meshikd/*.c the daemon,
# client/lib/*.c the client library, tests/unit/test_*.c one test program each.

B        ?= build
CC       ?= gcc
CXX      ?= g++
OPT      ?= -O2
SANFLAGS ?=
WARN     = -Wall -Wextra -Werror
CPPFLAGS = -D_GNU_SOURCE -I/usr/include/suitesparse -Iserver/meshik -Iproto -Iclient/lib
CFLAGS   = $(OPT) -g -std=c11 $(WARN) -fPIC -pthread $(SANFLAGS)
CXXFLAGS = $(OPT) -g -std=c++17 $(WARN) -fPIC -pthread $(SANFLAGS) -I/usr/include/draco
LDFLAGS  = -pthread $(SANFLAGS)

LIBMESHIK_LIBS = -lcholmod -lsuitesparseconfig -lopenblas -lm
PROTO_LIBS     = $(shell pkg-config --libs libcjson nettle 2>/dev/null || echo -lcjson -lnettle) -ldraco -lstdc++
HTTPD_LIBS     = $(shell pkg-config --libs libmicrohttpd 2>/dev/null || echo -lmicrohttpd)
# The client library's HTTP and TLS: libcurl, GnuTLS build (libcurl4-gnutls-dev).
CURL_LIBS      = $(shell pkg-config --libs libcurl 2>/dev/null || echo -lcurl)

MESHIK_SRC  = $(wildcard server/meshik/*.c)
PROTO_SRC   = $(wildcard proto/*.c)
PROTO_CXX   = $(wildcard proto/*.cc)
DAEMON_SRC  = $(wildcard server/meshikd/*.c)
CLIENT_SRC  = $(wildcard client/lib/*.c)
UNIT_SRC    = $(wildcard tests/unit/test_*.c)
UNIT_BIN    = $(patsubst tests/unit/%.c,$(B)/tests/%,$(UNIT_SRC))
HDRS        = $(wildcard server/meshik/*.h proto/*.h client/lib/*.h server/meshikd/*.h tests/unit/*.h)

PROGRAMS = $(B)/meshik-solve $(B)/meshik-genmesh $(B)/bench_solver $(B)/bench_formats
ifneq ($(DAEMON_SRC),)
PROGRAMS += $(B)/meshikd
endif
ifneq ($(CLIENT_SRC),)
PROGRAMS += $(B)/libmeshikclient.a $(B)/libmeshikclient.so
endif
ifneq ($(wildcard client/cli/*.c),)
PROGRAMS += $(B)/meshik
endif
ifneq ($(wildcard client/examples/engine_loop.c),)
PROGRAMS += $(B)/meshik-engine-loop
endif

.PHONY: all deps test demo bench san fuzz clean web check-deps
all: $(PROGRAMS) $(UNIT_BIN) web

# Header dependencies come from the compiler (-MMD): an object is rebuilt
# when a header it includes changes, and only then.
$(B)/obj/%.o: %.c
	@mkdir -p $(dir $@)
	$(CC) $(CPPFLAGS) $(CFLAGS) -MMD -MP -c $< -o $@
$(B)/obj/%.o: %.cc
	@mkdir -p $(dir $@)
	$(CXX) $(CPPFLAGS) $(CXXFLAGS) -MMD -MP -c $< -o $@
-include $(shell find $(B)/obj -name '*.d' 2>/dev/null)
# (unit tests write theirs to $(B)/obj/tests)

$(B)/libmeshik.a: $(patsubst %.c,$(B)/obj/%.o,$(MESHIK_SRC))
	@rm -f $@; ar rcs $@ $^
$(B)/libmeshikproto.a: $(patsubst %.c,$(B)/obj/%.o,$(PROTO_SRC)) $(patsubst %.cc,$(B)/obj/%.o,$(PROTO_CXX))
	@rm -f $@; ar rcs $@ $^ $(if $^,,$(error proto/ has no sources))

$(B)/meshik-solve: $(B)/obj/server/cli/meshik_solve.o $(B)/libmeshik.a
	$(CC) $(LDFLAGS) $^ -o $@ -lcjson $(LIBMESHIK_LIBS)
$(B)/meshik-genmesh: $(B)/obj/server/cli/meshik_genmesh.o $(B)/libmeshik.a
	$(CC) $(LDFLAGS) $^ -o $@ $(LIBMESHIK_LIBS)
# The daemon's layers (all but main.c) as libmeshikd.a: meshikd = main + lib,
# and the unit tests link the same archive.
$(B)/libmeshikd.a: $(patsubst %.c,$(B)/obj/%.o,$(filter-out server/meshikd/main.c,$(DAEMON_SRC)))
	@rm -f $@; ar rcs $@ $^
$(B)/meshikd: $(B)/obj/server/meshikd/main.o $(B)/libmeshikd.a $(B)/libmeshik.a $(B)/libmeshikproto.a
	$(CC) $(LDFLAGS) $^ -o $@ $(HTTPD_LIBS) $(PROTO_LIBS) $(LIBMESHIK_LIBS)
$(B)/libmeshikclient.a: $(patsubst %.c,$(B)/obj/%.o,$(CLIENT_SRC)) $(patsubst %.c,$(B)/obj/%.o,$(PROTO_SRC)) $(patsubst %.cc,$(B)/obj/%.o,$(PROTO_CXX))
	@rm -f $@; ar rcs $@ $^
$(B)/libmeshikclient.so: $(patsubst %.c,$(B)/obj/%.o,$(CLIENT_SRC)) $(patsubst %.c,$(B)/obj/%.o,$(PROTO_SRC)) $(patsubst %.cc,$(B)/obj/%.o,$(PROTO_CXX))
	$(CXX) -shared $(LDFLAGS) $^ -o $@ $(CURL_LIBS) $(PROTO_LIBS) -lm
$(B)/meshik: $(patsubst %.c,$(B)/obj/%.o,$(wildcard client/cli/*.c)) $(B)/libmeshikclient.a
	$(CC) $(LDFLAGS) $^ -o $@ $(CURL_LIBS) $(PROTO_LIBS) -lm
$(B)/meshik-engine-loop: $(B)/obj/client/examples/engine_loop.o $(B)/libmeshikclient.a
	$(CC) $(LDFLAGS) $^ -o $@ $(CURL_LIBS) $(PROTO_LIBS) -lm

$(B)/bench_solver: tests/bench/bench_solver.c tests/bench/bench_util.h $(B)/libmeshik.a
	$(CC) $(CPPFLAGS) $(CFLAGS) $< -o $@ $(B)/libmeshik.a $(LIBMESHIK_LIBS) $(LDFLAGS)
$(B)/bench_formats: tests/bench/bench_formats.c tests/bench/bench_util.h $(B)/libmeshik.a $(B)/libmeshikproto.a
	$(CC) $(CPPFLAGS) $(CFLAGS) $< -o $@ $(B)/libmeshik.a $(B)/libmeshikproto.a $(PROTO_LIBS) $(LIBMESHIK_LIBS) $(LDFLAGS)

# Unit tests link everything that exists (static archives: only what is used is pulled in).
UNIT_LIBS = $(if $(DAEMON_SRC),$(B)/libmeshikd.a) $(B)/libmeshik.a $(if $(PROTO_SRC)$(PROTO_CXX),$(B)/libmeshikproto.a) $(if $(CLIENT_SRC),$(B)/libmeshikclient.a)
$(B)/tests/%: tests/unit/%.c $(UNIT_LIBS) $(HDRS)
	@mkdir -p $(dir $@)
	@mkdir -p $(B)/obj/tests
	$(CC) $(CPPFLAGS) $(CFLAGS) -MMD -MP -MF $(B)/obj/tests/$*.d -MT $@ $< -o $@ $(filter-out $(B)/libmeshikproto.a,$(UNIT_LIBS)) $(if $(PROTO_SRC)$(PROTO_CXX),$(B)/libmeshikproto.a) $(HTTPD_LIBS) $(CURL_LIBS) $(PROTO_LIBS) $(LIBMESHIK_LIBS) $(LDFLAGS)

# Browser front-end: three.js from npm, copied into build/web at build time.
web:
	@if [ -f client/web/package.json ]; then $(MAKE) --no-print-directory -C client/web B=$(abspath $(B)); fi

# --- dependencies ------------------------------------------------------------
DEB_PKGS = build-essential pkg-config libsuitesparse-dev libopenblas-dev libmicrohttpd-dev \
           libcjson-dev nettle-dev libdraco-dev draco curl python3 python3-websockets \
           chromium clang libclang-rt-14-dev valgrind nginx wrk openssl \
           libcurl4-gnutls-dev ca-certificates
# Tools that may come from elsewhere than Debian's package of that name
# (this machine's Node.js is NodeSource's, whose nodejs bundles npm and
# conflicts with Debian's npm): installed only when the command is missing.
DEB_CMDS = node:nodejs npm:npm
define missing_pkgs
missing=""; \
for p in $(DEB_PKGS); do \
  dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "install ok installed" || missing="$$missing $$p"; \
done; \
for pc in $(DEB_CMDS); do command -v $${pc%%:*} >/dev/null 2>&1 || missing="$$missing $${pc#*:}"; done
endef
deps:
	@$(missing_pkgs); \
	if [ -n "$$missing" ]; then \
	  echo "make deps: installing$$missing"; \
	  SUDO=""; [ "$$(id -u)" = 0 ] || SUDO=sudo; \
	  policy=""; \
	  if [ ! -e /usr/sbin/policy-rc.d ]; then \
	    policy=/usr/sbin/policy-rc.d; \
	    trap "$$SUDO rm -f $$policy" EXIT; trap 'exit 130' INT TERM HUP; \
	    printf '#!/bin/sh\n# make deps: no service starts at install (nginx postinst; CI has no init)\nexit 101\n' | $$SUDO tee $$policy >/dev/null; \
	    $$SUDO chmod 755 $$policy; \
	  fi; \
	  $$SUDO apt-get update -q && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -q --no-install-recommends $$missing; \
	else echo "make deps: all Debian packages present"; fi

# Run deps only when something is missing (cheap check), then build.
check-deps:
	@$(missing_pkgs); if [ -n "$$missing" ]; then $(MAKE) --no-print-directory deps; fi

test: check-deps
	@$(MAKE) --no-print-directory all
	@bash tests/run.sh $(B)

san:
	@$(MAKE) --no-print-directory B=build-san OPT=-O1 SANFLAGS="-fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined" all

# Every tests/integration/fuzz_*.sh, each target FUZZ_SECONDS long; the
# corpus each one grows is kept in $(B)/fuzz/<target>/corpus.
FUZZ_SECONDS ?= 300
fuzz:
	@mkdir -p tests/artifacts/fuzz; t0=tests/artifacts/fuzz/.started; touch $$t0; st=0; \
	for s in tests/integration/fuzz_*.sh; do \
	  MESHIK_ROOT=$(CURDIR) MESHIK_BUILD=$(abspath $(B)) FUZZ_SECONDS=$(FUZZ_SECONDS) bash $$s || st=1; \
	done; \
	new=$$(find tests/artifacts/fuzz -type f -newer $$t0 \( -name 'crash-*' -o -name 'leak-*' -o -name 'oom-*' -o -name 'timeout-*' \)); \
	if [ $$st = 0 ] && [ -z "$$new" ]; then echo "make fuzz: no crash, leak, OOM or timeout in any target"; \
	else echo "make fuzz: FAILED; failing inputs:"; for f in $$new; do echo "  $$f"; done; st=1; fi; \
	exit $$st

demo: check-deps
	@$(MAKE) --no-print-directory all
	@bash tests/demo.sh $(B)

bench: check-deps
	@$(MAKE) --no-print-directory all
	@bash tests/bench/run.sh $(B)

clean:
	rm -rf build build-san

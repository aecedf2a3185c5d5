# client/web - the browser posing front-end, turned into static files.
#
#   make -C client/web B=/abs/build/dir
#
# There is no bundler: three.js's ES modules are copied as they are from
# node_modules into $(B)/web/three/ and index.html maps the bare specifier
# "three" (and "three/addons/") onto them with an import map, so the page
# needs nothing but meshikd, which serves $(B)/web at / and /web/.
# `npm ci` runs only when node_modules is missing or package-lock.json is
# newer than the last install (the stamp file records that install).

B     ?= $(abspath ../../build)
OUT   := $(B)/web
THREE := node_modules/three
STAMP := node_modules/.meshik-installed

APP_FILES := index.html app.js proto.js style.css review.js
# three.module.js imports ./three.core.js; the addons import "three".
THREE_FILES := build/three.module.js build/three.core.js LICENSE
ADDON_FILES := controls/OrbitControls.js controls/TransformControls.js \
               exporters/GLTFExporter.js exporters/OBJExporter.js \
               loaders/GLTFLoader.js utils/BufferGeometryUtils.js utils/SkeletonUtils.js

.PHONY: all clean
all: $(STAMP)
	@mkdir -p $(OUT)/three/addons/controls $(OUT)/three/addons/exporters \
	          $(OUT)/three/addons/loaders $(OUT)/three/addons/utils
	@cp -p $(APP_FILES) $(OUT)/
	@for f in $(THREE_FILES); do cp -p $(THREE)/$$f $(OUT)/three/; done
	@for f in $(ADDON_FILES); do cp -p $(THREE)/examples/jsm/$$f $(OUT)/three/addons/$$f; done
	@echo "web: $(OUT) (three $$(node -p 'require("./$(THREE)/package.json").version'))"

$(STAMP): package-lock.json package.json
	npm ci --no-audit --no-fund
	@touch $@

clean:
	rm -rf $(OUT)

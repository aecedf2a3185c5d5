// gltf_validate.mjs FILE.glb - runs the Khronos glTF validator (npm
// gltf-validator, installed with client/web's packages) on a file and
// prints one JSON line: {"errors": n, "warnings": n, "infos": n,
// "messages": [first 20 error/warning messages]}. Exit 0 when it ran,
// 2 when the validator is not installed (the caller SKIPs, saying so).
import { readFileSync } from "node:fs";
import { createRequire } from "node:module";
import path from "node:path";

const root = process.env.MESHIK_ROOT || path.resolve(path.dirname(new URL(import.meta.url).pathname), "../../..");
const require = createRequire(path.join(root, "client/web/package.json"));
let validator;
try {
	validator = require("gltf-validator");
} catch (e) {
	console.log(JSON.stringify({ missing: String(e) }));
	process.exit(2);
}
const data = new Uint8Array(readFileSync(process.argv[2]));
const report = await validator.validateBytes(data, { maxIssues: 100 });
const msgs = (report.issues.messages || []).filter((m) => m.severity <= 1).slice(0, 20);
console.log(JSON.stringify({
	errors: report.issues.numErrors, warnings: report.issues.numWarnings,
	infos: report.issues.numInfos, messages: msgs,
	animations: report.info && report.info.animationCount, morph: report.info && report.info.hasMorphTargets,
}));

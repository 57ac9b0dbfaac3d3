'use strict';
// Runs oref0's own determine-basal test file (shipped in the npm package, read where npm put it) with
// a minimal mocha/should stand-in, and records every determine_basal call of every case: its
// arguments, the instant it ran, its answer, and whether the case's own assertions held.
// Prints one JSON document on stdout: {"cases": [{"name", "passed", "error", "calls": [...]}]}.
//
// Usage: node oref0_replay.js OREF0_DIR [TEST_FILE]   (TEST_FILE defaults to tests/determine-basal.test.js)

const path = require('path');
const Module = require('module');

const OREF0 = path.resolve(process.argv[2]);
const TEST_FILE = process.argv[3] ? path.resolve(process.argv[3]) : path.join(OREF0, 'tests', 'determine-basal.test.js');
const DETERMINE = require.resolve(path.join(OREF0, 'lib', 'determine-basal', 'determine-basal.js'));
const TEMP_FUNCTIONS = require(path.join(OREF0, 'lib', 'basal-set-temp'));

// oref0 narrates on console.error; the JSON on stdout is the only output wanted
console.error = function () {};
console.log = function () {};
const writeErr = process.stderr.write.bind(process.stderr);
process.stderr.write = function () {
    return true;
};

// -- the should stand-in: the assertions the file uses (equal is ===, as should.js has it) --------
function Assertion(obj) {
    this.obj = obj;
    this.be = this;
}
function fail(msg) {
    throw new Error(msg);
}
Assertion.prototype.equal = function (v) {
    if (this.obj !== v) fail('expected ' + JSON.stringify(this.obj) + ' to equal ' + JSON.stringify(v));
};
Assertion.prototype.above = function (v) {
    if (!(this.obj > v)) fail('expected ' + this.obj + ' to be above ' + v);
};
Assertion.prototype.below = function (v) {
    if (!(this.obj < v)) fail('expected ' + this.obj + ' to be below ' + v);
};
Assertion.prototype.match = function (re) {
    if (!re.test(String(this.obj))) fail('expected ' + JSON.stringify(this.obj) + ' to match ' + re);
};
Object.defineProperty(Object.prototype, 'should', {
    get: function () {
        return new Assertion(this !== null && this !== undefined ? this.valueOf() : this);
    },
    configurable: true,
    enumerable: false,
});
const should = {
    exist: function (x) {
        if (x === undefined || x === null) fail('expected to exist');
    },
    not: {exist: function (x) {
        if (x !== undefined && x !== null) fail('expected not to exist');
    }},
};

// -- determine_basal, recorded -------------------------------------------------------------------
const determineBasal = require(DETERMINE);
let current = null;
function encode(arg) {
    if (arg === TEMP_FUNCTIONS) {
        return 'tempBasalFunctions';
    }
    return arg === undefined ? null : JSON.parse(JSON.stringify(arg));
}
function recorded() {
    const args = Array.prototype.slice.call(arguments).map(encode);
    const now = Date.now();
    const out = determineBasal.apply(null, arguments);
    if (current !== null) {
        current.calls.push({args: args, now_ms: now,
            output: {rate: out.rate, duration: out.duration, units: out.units, error: out.error}});
    }
    return out;
}

const originalRequire = Module.prototype.require;
Module.prototype.require = function (id) {
    if (id === 'should') {
        return should;
    }
    const resolved = Module._resolveFilename(id, this);
    return resolved === DETERMINE ? recorded : originalRequire.apply(this, arguments);
};

// -- describe / it ------------------------------------------------------------------------------
const cases = [];
const prefix = [];
global.describe = function (name, body) {
    prefix.push(name);
    body();
    prefix.pop();
};
global.it = function (name, body) {
    current = {name: prefix.concat([name]).join(' / '), passed: true, error: '', calls: []};
    try {
        body();
    } catch (e) {
        current.passed = false;
        current.error = String(e && e.message ? e.message : e);
    }
    cases.push(current);
    current = null;
};

try {
    require(TEST_FILE);
} catch (e) {
    writeErr('cannot run ' + TEST_FILE + ': ' + e + '\n');
    process.exit(1);
}
process.stdout.write(JSON.stringify({cases: cases}) + '\n');

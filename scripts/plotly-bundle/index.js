'use strict';
// The Plotly the dashboard ships: its core (with the scatter trace) and the two other trace
// types the pages draw, box and parcoords. A quarter of the size of the full plotly.min.js,
// which the study page parsed before it could draw anything (README, Dashboard).
var Plotly = require('plotly.js/lib/core');

Plotly.register([require('plotly.js/lib/box'), require('plotly.js/lib/parcoords')]);

module.exports = Plotly;
